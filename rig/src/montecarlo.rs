//! `rig montecarlo`: N seeded flights per controller over the stated distributions, with
//! per-metric mean, median, 5/95 % quantiles and bootstrap confidence intervals. Flight `i`
//! of every controller flies the same draw (paired), and crashed or diverged flights are
//! counted, never averaged in.

use crate::campaign::{f4, write_shard, CampaignOptions, Finish};
use crate::cli::FlightOptions;
use crate::cli::LawChoice;
use crate::progress::Progress;
use anyhow::Context;
use quadrig::campaign::{
    derive_seed, fly, stream, summarize, Cost, Distributions, Outcome, Summary,
};
use quadrig::control::ControllerKind;
use quadrig::sim::Status;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Shard-file kind.
pub const KIND: &str = "montecarlo";

/// Most flights per controller `--flights` takes.
pub const MAX_FLIGHTS: u64 = 1_000_000;

/// `rig montecarlo` options.
#[derive(clap::Args, Debug, Clone)]
#[command(mut_arg("out", crate::cli::campaign_out))]
pub struct MonteCarloArgs {
    #[command(flatten)]
    pub flight: FlightOptions,
    /// Controllers, comma-separated: built-in families and the names of plug-in laws this
    /// program registered (docs/controllers.md); each flies the same draws.
    #[arg(long, value_delimiter = ',', default_value = "bc,smc,bsmc,fobsmc,pid",
          value_parser = LawChoice::parse)]
    pub controllers: Vec<LawChoice>,
    /// Flights per controller, 1..=1000000.
    #[arg(short = 'n', long, default_value_t = 200)]
    pub flights: usize,
    /// Weight lambda of the effort term in the reported cost.
    #[arg(long, default_value_t = 0.1)]
    pub lambda: f64,
    /// No randomness (every flight nominal; a determinism check).
    #[arg(long)]
    pub nominal: bool,
    /// A controller that runs as a process of its own (--ctrl-bin or --ctrl-cmd): each
    /// flight is then one lockstep `rig run` of its draw, one after another (the same draws
    /// and the same cost as in process; lockstep is bit-identical to it), sharded as usual.
    #[command(flatten)]
    pub outside: crate::cli::OutsideController,
    /// With --ctrl-bin or --ctrl-cmd: keep each flight's run directory under OUT/runs
    /// (by default only its outcome is kept).
    #[arg(long)]
    pub keep_runs: bool,
    /// With --ctrl-bin or --ctrl-cmd: where plant-proc and mixer-proc are [default: next to
    /// this executable].
    #[arg(long, value_name = "DIR")]
    pub bin_dir: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub campaign: CampaignOptions,
}

/// Everything the result depends on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MonteCarloSpec {
    /// Airframe preset.
    pub airframe: String,
    /// Scenario.
    pub scenario: String,
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// Duration, s.
    pub duration_s: f64,
    /// Controllers, by name (a built-in family or a plug-in law).
    pub controllers: Vec<String>,
    /// Flights per controller.
    pub flights: usize,
    /// Seed.
    pub seed: u64,
    /// Cost.
    pub cost: Cost,
    /// Distributions.
    pub distributions: Distributions,
    /// FNV-1a of the resolved base configurations (gains from a `--config` file included).
    pub base_hash: String,
}

/// One metric's statistics over the flights that flew (`ok`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Metric {
    /// Name.
    pub name: String,
    /// Statistics.
    pub stats: Summary,
}

/// One controller's statistics.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ControllerStats {
    /// Controller.
    pub controller: String,
    /// Flights.
    pub flights: usize,
    /// Flights that flew the whole duration.
    pub ok: usize,
    /// Crashed flights (not in the statistics).
    pub crashed: usize,
    /// Diverged flights (not in the statistics).
    pub diverged: usize,
    /// Metrics over the `ok` flights.
    pub metrics: Vec<Metric>,
}

/// A paired comparison with FOBSMC on the flights both flew.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Paired {
    /// The other controller.
    pub other: String,
    /// Flights both flew `ok`.
    pub n: usize,
    /// cost(fobsmc) - cost(other) per flight: statistics with the bootstrap CI of the mean.
    pub cost_diff: Summary,
    /// Whether the CI excludes 0: "fobsmc-better", "other-better" or "no-significant-difference".
    pub verdict: String,
}

/// The result (`montecarlo.json`).
#[derive(Debug, Serialize, Deserialize)]
pub struct MonteCarloResult {
    /// The campaign.
    pub spec: MonteCarloSpec,
    /// Per controller.
    pub controllers: Vec<ControllerStats>,
    /// FOBSMC against each other controller (when FOBSMC flew).
    pub paired: Vec<Paired>,
    /// Every flight, controller-major.
    pub flights: Vec<Outcome>,
}

/// Runs `rig montecarlo`.
pub fn main(a: MonteCarloArgs) -> anyhow::Result<()> {
    crate::campaign::init_threads(a.campaign.threads)?;
    quadrig::config::count_in("--flights", a.flights as u64, 1, MAX_FLIGHTS)?;
    crate::cli::finite_arg("--lambda", a.lambda, 0.0)?;
    if a.controllers
        .contains(&LawChoice::Builtin(ControllerKind::OpenLoop))
    {
        anyhow::bail!("open-loop is not a Monte Carlo controller");
    }
    if a.outside.ctrl_cmd.is_some()
        && (a.controllers.len() != 1 || matches!(a.controllers[0], LawChoice::Builtin(_)))
    {
        anyhow::bail!(
            "--ctrl-cmd flies one outside controller: give --controllers NAME, its name in \
             the tables (not a built-in one)"
        );
    }
    let bases = a
        .controllers
        .iter()
        .map(|k| {
            let mut cfg = a.flight.resolve(Some(k), None)?;
            if a.outside.any() {
                a.outside.apply(&mut cfg, true, false)?;
            } else {
                crate::cli::check_in_process(&cfg)?;
            }
            Ok(cfg)
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let first = bases.first().context("no controller")?;
    let all: String = bases.iter().map(|c| c.to_toml()).collect();
    let spec = MonteCarloSpec {
        airframe: first.airframe.preset.clone(),
        scenario: first.scenario.name.clone(),
        rate_hz: first.sim.rate_hz,
        duration_s: first.sim.duration_s,
        controllers: a
            .controllers
            .iter()
            .map(|c| c.as_str().to_string())
            .collect(),
        flights: a.flights,
        seed: a.campaign.seed,
        cost: Cost {
            lambda: a.lambda,
            ..Cost::default()
        },
        distributions: if a.nominal {
            Distributions::nominal()
        } else {
            Distributions::default()
        },
        base_hash: format!(
            "{:016x}",
            all.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
            })
        ),
    };
    let total = spec.controllers.len() * spec.flights;
    let range = a.campaign.shard.map_or(0..total, |s| s.range(total));
    let n = range.len();
    let progress = Progress::new(n as u64, a.campaign.output.json);
    let draw = |u: usize| {
        let (c, i) = (u / spec.flights, u % spec.flights);
        let seed = derive_seed(spec.seed, stream::MONTECARLO, i as u64);
        (c, i, spec.distributions.sample(&bases[c], seed))
    };
    let done = |c: usize, i: usize| {
        progress.inc(1);
        progress.set_message(format!(
            "{} flight {} · {}/{n} done",
            spec.controllers[c],
            i + 1,
            progress.position()
        ));
    };
    let units: Vec<(usize, Outcome)> = if a.outside.any() {
        // One rig at a time: its processes take the CPUs and shared memory of a run.
        range
            .map(|u| {
                let (c, i, cfg) = draw(u);
                let out =
                    fly_as_processes(&a, &cfg, &spec, &format!("{}-{i}", spec.controllers[c]))?;
                done(c, i);
                Ok((u, out))
            })
            .collect::<anyhow::Result<_>>()?
    } else {
        range
            .into_par_iter()
            .map(|u| {
                let (c, i, cfg) = draw(u);
                let out = fly(&cfg, &spec.cost);
                done(c, i);
                (u, out)
            })
            .collect()
    };
    progress.finish();
    if let Some(s) = a.campaign.shard {
        let p = write_shard(&a.campaign.output.out, KIND, &spec, s, total, units)?;
        println!("{}", p.display());
        return Ok(());
    }
    finish(
        &spec,
        units.into_iter().map(|u| u.1).collect(),
        &a.campaign.output,
    )
}

/// One drawn flight as a lockstep `rig run` of the outside controller: its configuration
/// written to `OUT/flights/<label>.toml`, flown, and scored from its recording like an
/// in-process flight ([`quadrig::campaign::Scorer`]). A run that failed (its controller
/// died or hung) is scored as diverged; its run directory is kept only with --keep-runs.
fn fly_as_processes(
    a: &MonteCarloArgs,
    cfg: &quadrig::config::RunConfig,
    spec: &MonteCarloSpec,
    label: &str,
) -> anyhow::Result<Outcome> {
    let out = &a.campaign.output.out;
    let flights = out.join("flights");
    std::fs::create_dir_all(&flights).with_context(|| format!("creating {}", flights.display()))?;
    let path = flights.join(format!("{label}.toml"));
    crate::output::write_atomic(&path, cfg.to_toml().as_bytes())?;
    let args = crate::run::RunArgs {
        flight: FlightOptions {
            config: Some(path),
            ..Default::default()
        },
        mode: Some(quadrig_runtime::Mode::Lockstep),
        output: crate::cli::OutputOptions {
            out: out.join("runs"),
            json: true,
            no_plots: true,
        },
        outside: a.outside.clone(),
        bin_dir: a.bin_dir.clone(),
        ..Default::default()
    };
    let run = crate::run::execute(&args)?;
    let rows = quadrig_mcap::read_rows(&run.dir)?;
    let mut score = quadrig::campaign::Scorer::new(cfg);
    rows.iter().for_each(|r| score.push(r));
    let diverged = run.report.failure.is_some() || run.report.metrics.status == Status::Diverged;
    // The final state's crash (the rows do not hold it), as in process.
    score.crashed |= run.report.metrics.status == Status::Crashed;
    if !a.keep_runs {
        std::fs::remove_dir_all(&run.dir)
            .with_context(|| format!("removing {}", run.dir.display()))?;
    }
    Ok(score.finish(diverged, &spec.cost))
}

/// The metrics reported, with how each is read from an outcome.
type Getter = fn(&Outcome) -> f64;
const METRICS: [(&str, Getter); 9] = [
    ("cost", |o| o.cost),
    ("iae_sum", |o| o.iae.iter().sum()),
    ("iae_x", |o| o.iae[0]),
    ("iae_y", |o| o.iae[1]),
    ("iae_z", |o| o.iae[2]),
    ("iae_psi", |o| o.iae[3]),
    ("effort", |o| o.effort),
    ("chattering_tv", |o| o.chattering),
    ("saturation", |o| o.saturation),
];

/// Builds the result from all flights and writes `montecarlo.{json,txt}` and the plots.
pub fn finish(spec: &MonteCarloSpec, flights: Vec<Outcome>, o: &Finish) -> anyhow::Result<()> {
    let n = spec.flights;
    let bs = |c: usize, m: usize| derive_seed(spec.seed, stream::BOOTSTRAP, (c * 100 + m) as u64);
    let mut stats = Vec::new();
    for (c, kind) in spec.controllers.iter().enumerate() {
        let fl = &flights[c * n..(c + 1) * n];
        let ok: Vec<&Outcome> = fl.iter().filter(|f| f.status == Status::Ok).collect();
        let count = |s: Status| fl.iter().filter(|f| f.status == s).count();
        let metrics = METRICS
            .iter()
            .enumerate()
            .map(|(m, (name, get))| {
                let v: Vec<f64> = ok.iter().map(|f| get(f)).collect();
                Metric {
                    name: (*name).into(),
                    stats: summarize(&v, bs(c, m)),
                }
            })
            .collect();
        stats.push(ControllerStats {
            controller: kind.clone(),
            flights: n,
            ok: ok.len(),
            crashed: count(Status::Crashed),
            diverged: count(Status::Diverged),
            metrics,
        });
    }
    let mut paired = Vec::new();
    if let Some(fi) = spec
        .controllers
        .iter()
        .position(|k| k == ControllerKind::Fobsmc.as_str())
    {
        for (c, kind) in spec.controllers.iter().enumerate() {
            if c == fi {
                continue;
            }
            let d: Vec<f64> = (0..n)
                .filter_map(|i| {
                    let (f, x) = (&flights[fi * n + i], &flights[c * n + i]);
                    (f.status == Status::Ok && x.status == Status::Ok).then_some(f.cost - x.cost)
                })
                .collect();
            let s = summarize(&d, bs(c, 99));
            let verdict = if s.ci_hi < 0.0 {
                "fobsmc-better"
            } else if s.ci_lo > 0.0 {
                "other-better"
            } else {
                "no-significant-difference"
            };
            paired.push(Paired {
                other: kind.clone(),
                n: d.len(),
                cost_diff: s,
                verdict: verdict.into(),
            });
        }
    }
    let text = table(spec, &stats, &paired);
    let r = MonteCarloResult {
        spec: spec.clone(),
        controllers: stats,
        paired,
        flights,
    };
    let json = serde_json::to_string_pretty(&r)?;
    std::fs::create_dir_all(&o.out).with_context(|| format!("creating {}", o.out.display()))?;
    crate::output::write_atomic(&o.out.join("montecarlo.json"), json.as_bytes())?;
    crate::output::write_atomic(&o.out.join("montecarlo.txt"), text.as_bytes())?;
    if o.plots() {
        for (m, title) in [
            ("cost", "cost J (ok flights)"),
            ("iae_sum", "sum of IAE x, y, z, psi (ok flights)"),
            ("effort", "normalised effort E (ok flights)"),
        ] {
            let boxes: Vec<(String, Summary)> = r
                .controllers
                .iter()
                .filter_map(|c| {
                    let s = c.metrics.iter().find(|x| x.name == m)?.stats;
                    Some((
                        format!("{} ({} fail)", c.controller, c.crashed + c.diverged),
                        s,
                    ))
                })
                .collect();
            crate::report::plot::campaign::boxes(
                &o.out,
                &format!("montecarlo-{m}"),
                &format!(
                    "{title}, {} / {}, N = {}",
                    spec.scenario, spec.airframe, spec.flights
                ),
                &boxes,
            )?;
        }
    }
    o.print(&json, &text, "output", &o.out);
    Ok(())
}

fn table(spec: &MonteCarloSpec, stats: &[ControllerStats], paired: &[Paired]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Monte Carlo: {} / {}, {} flights per controller, {} s at {} Hz, seed {}",
        spec.scenario, spec.airframe, spec.flights, spec.duration_s, spec.rate_hz, spec.seed
    );
    let _ = writeln!(
        s,
        "{:<8}{:>5}{:>8}{:>9}  {:<14}{:>10}{:>10}{:>10}{:>10}{:>22}",
        "ctrl",
        "ok",
        "crashed",
        "diverged",
        "metric",
        "mean",
        "median",
        "q05",
        "q95",
        "95% CI of mean"
    );
    for c in stats {
        for (j, m) in c.metrics.iter().enumerate() {
            let head = if j == 0 {
                format!(
                    "{:<8}{:>5}{:>8}{:>9}",
                    c.controller.as_str(),
                    c.ok,
                    c.crashed,
                    c.diverged
                )
            } else {
                format!("{:<30}", "")
            };
            let st = &m.stats;
            let _ = writeln!(
                s,
                "{head}  {:<14}{:>10}{:>10}{:>10}{:>10}{:>22}",
                m.name,
                f4(st.mean),
                f4(st.median),
                f4(st.q05),
                f4(st.q95),
                format!("[{}, {}]", f4(st.ci_lo), f4(st.ci_hi))
            );
        }
    }
    if !paired.is_empty() {
        let _ = writeln!(
            s,
            "paired cost difference fobsmc - other on flights both flew (95 % bootstrap CI):"
        );
        for p in paired {
            let d = &p.cost_diff;
            let _ = writeln!(
                s,
                "  vs {:<6} n={:<5} mean {:>10} [{}, {}]  {}",
                p.other.as_str(),
                p.n,
                f4(d.mean),
                f4(d.ci_lo),
                f4(d.ci_hi),
                p.verdict
            );
        }
    }
    s
}
