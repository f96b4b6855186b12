//! `rig tune` and `rig sweep-alpha --tuned`: every controller's gains optimised by CMA-ES
//! (the `cmaes` crate) on one cost, with the same budget and the same seeds.
//!
//! CMA-ES because it is the standard derivative-free optimizer for noisy, ill-scaled
//! continuous problems of 6-17 parameters like these, it evaluates a whole population per
//! generation (which parallelises cleanly with rayon, and `cmaes` keeps candidate order when it
//! does), and `cmaes` is seeded (ChaCha12), pure Rust and maintained. argmin's Nelder-Mead
//! evaluates one point at a time, and its particle swarm needs many more evaluations.

use crate::campaign::{f4, write_shard, CampaignOptions, Finish};
use crate::cli::FlightOptions;
use crate::cli::LawChoice;
use crate::progress::Progress;
use anyhow::Context;
use quadrig::campaign::{
    derive_seed, fly, from_params, param_names, stream, summarize, to_params, with_tuned, Cost,
    Distributions, Summary, Tuned,
};
use quadrig::config::RunConfig;
use quadrig::control::{ControllerKind, TunedGains};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// Shard-file kind of `rig tune`.
pub const KIND: &str = "tune";
/// Shard-file kind of `rig sweep-alpha --tuned`.
pub const SWEEP_KIND: &str = "sweep-alpha-tuned";

/// `rig tune` options.
#[derive(clap::Args, Debug, Clone)]
#[command(mut_arg("out", crate::cli::campaign_out))]
pub struct TuneArgs {
    #[command(flatten)]
    pub flight: FlightOptions,
    #[command(flatten)]
    pub tune: TuneOptions,
    #[command(flatten)]
    pub campaign: CampaignOptions,
}

/// What tuning a controller takes.
#[derive(clap::Args, Debug, Clone)]
pub struct TuneOptions {
    /// Controllers to tune, comma-separated: built-in families and the names of plug-in
    /// laws this program registered (their declared parameters are searched).
    #[arg(long, value_delimiter = ',', default_value = "bc,smc,bsmc,fobsmc,pid",
          value_parser = LawChoice::parse)]
    pub controllers: Vec<LawChoice>,
    /// Scenarios of the training set, comma-separated (built-in names) [default: --scenario,
    /// else fixed-point].
    #[arg(long, value_delimiter = ',')]
    pub scenarios: Vec<String>,
    /// Cost evaluations per controller (a multiple of --population).
    #[arg(long, default_value_t = 240)]
    pub budget: usize,
    /// CMA-ES population per generation (the same for every controller).
    #[arg(long, default_value_t = 12)]
    pub population: usize,
    /// CMA-ES initial step, in log-gain units.
    #[arg(long, default_value_t = 0.5)]
    pub sigma: f64,
    /// Training flights per scenario in one cost evaluation.
    #[arg(long, default_value_t = 4)]
    pub train: usize,
    /// Held-out flights per scenario the tuned and the rule's gains are compared on.
    #[arg(long, default_value_t = 32)]
    pub holdout: usize,
    /// Weight lambda of the effort term in the cost.
    #[arg(long, default_value_t = 0.1)]
    pub lambda: f64,
    /// Train and check without randomness (exact model, no wind, noise or offsets).
    #[arg(long)]
    pub nominal: bool,
}

/// Everything a tuning campaign's result depends on (thread count and shard excepted).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TuneSpec {
    /// Airframe preset.
    pub airframe: String,
    /// Training scenarios.
    pub scenarios: Vec<String>,
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// Flight duration, s.
    pub duration_s: f64,
    /// Controllers, by name (the units of `rig tune`).
    pub controllers: Vec<String>,
    /// Alphas (the units of `sweep-alpha --tuned`, FOBSMC only; empty for `rig tune`).
    pub alphas: Vec<f64>,
    /// Evaluations per controller.
    pub budget: usize,
    /// CMA-ES population.
    pub population: usize,
    /// CMA-ES initial step.
    pub sigma: f64,
    /// Training flights per scenario.
    pub train: usize,
    /// Held-out flights per scenario.
    pub holdout: usize,
    /// Campaign seed.
    pub seed: u64,
    /// The cost.
    pub cost: Cost,
    /// The flight distributions.
    pub distributions: Distributions,
    /// FNV-1a of the resolved base configurations (flags and config file).
    pub base_hash: String,
}

/// One tuned controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TuneUnit {
    /// Controller.
    pub controller: String,
    /// Fixed alpha (sweep), if any.
    pub alpha_fixed: Option<f64>,
    /// Parameter names (log gains; logit alpha; a plug-in's as declared).
    pub params: Vec<String>,
    /// The tuning rule's parameters (the optimizer's start).
    pub start: Vec<f64>,
    /// The best parameters found.
    pub best: Vec<f64>,
    /// Cost evaluations spent.
    pub evaluations: usize,
    /// Training cost of the tuning rule.
    pub train_rule: f64,
    /// Training cost of the result (never above `train_rule`: the start is kept if nothing
    /// beat it).
    pub train_tuned: f64,
    /// Held-out cost of the rule's gains (failures at their penalty).
    pub holdout_rule: Summary,
    /// Held-out cost of the tuned gains.
    pub holdout_tuned: Summary,
    /// Held-out paired difference tuned - rule, per flight.
    pub holdout_diff: Summary,
    /// Held-out failed flights (crashed or diverged) with the rule's gains.
    pub holdout_failed_rule: usize,
    /// Held-out failed flights with the tuned gains.
    pub holdout_failed_tuned: usize,
    /// The tuned gains (a plug-in's parameters).
    pub gains: Tuned,
}

/// Base configuration per (controller, scenario index).
type Bases = BTreeMap<(String, usize), RunConfig>;

fn fnv(s: &str) -> String {
    format!(
        "{:016x}",
        s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
        })
    )
}

/// Resolves the base configuration of each (controller, scenario).
fn bases(
    flight: &FlightOptions,
    scenarios: &[String],
    kinds: &[LawChoice],
) -> anyhow::Result<Bases> {
    let mut m = BTreeMap::new();
    for k in kinds {
        for (i, s) in scenarios.iter().enumerate() {
            let mut f = flight.clone();
            f.scenario = Some(s.clone());
            let cfg = f.resolve(Some(k), None)?;
            crate::cli::check_in_process(&cfg)?;
            m.insert((k.as_str().to_string(), i), cfg);
        }
    }
    Ok(m)
}

fn make_spec(
    flight: &FlightOptions,
    t: &TuneOptions,
    seed: u64,
    kinds: &[LawChoice],
    alphas: &[f64],
) -> anyhow::Result<(TuneSpec, Bases)> {
    use quadrig::config::count_in;
    count_in("--budget", t.budget as u64, 2, 1_000_000)?;
    count_in("--population", t.population as u64, 2, 10_000)?;
    count_in("--train", t.train as u64, 1, 10_000)?;
    count_in("--holdout", t.holdout as u64, 1, 100_000)?;
    crate::cli::finite_arg("--sigma", t.sigma, f64::MIN_POSITIVE)?;
    crate::cli::finite_arg("--lambda", t.lambda, 0.0)?;
    if t.population < 2 || t.budget < t.population || !t.budget.is_multiple_of(t.population) {
        anyhow::bail!(
            "--budget ({}) must be a positive multiple of --population ({}, at least 2)",
            t.budget,
            t.population
        );
    }
    if t.train == 0 || t.holdout == 0 {
        anyhow::bail!("--train and --holdout must be at least 1");
    }
    let scenarios = if !t.scenarios.is_empty() {
        t.scenarios.clone()
    } else {
        vec![flight
            .scenario
            .clone()
            .unwrap_or_else(|| "fixed-point".into())]
    };
    let b = bases(flight, &scenarios, kinds)?;
    let first = b.values().next().context("no controller to tune")?;
    let all: String = b.values().map(|c| c.to_toml()).collect();
    let spec = TuneSpec {
        airframe: first.airframe.preset.clone(),
        scenarios,
        rate_hz: first.sim.rate_hz,
        duration_s: first.sim.duration_s,
        controllers: kinds.iter().map(|k| k.as_str().to_string()).collect(),
        alphas: alphas.to_vec(),
        budget: t.budget,
        population: t.population,
        sigma: t.sigma,
        train: t.train,
        holdout: t.holdout,
        seed,
        cost: Cost {
            lambda: t.lambda,
            ..Cost::default()
        },
        distributions: if t.nominal {
            Distributions::nominal()
        } else {
            Distributions::default()
        },
        base_hash: fnv(&all),
    };
    Ok((spec, b))
}

/// The flights of one stream for one controller: every scenario x `count` seeds.
fn flights(spec: &TuneSpec, b: &Bases, kind: &str, which: u64, count: usize) -> Vec<RunConfig> {
    let ns = spec.scenarios.len();
    (0..count)
        .flat_map(|j| (0..ns).map(move |s| (j, s)))
        .map(|(j, s)| {
            let seed = derive_seed(spec.seed, which, (j * ns + s) as u64);
            spec.distributions.sample(&b[&(kind.to_string(), s)], seed)
        })
        .collect()
}

/// Mean cost of `tuned` over `set`, flights in order.
fn cost_on(set: &[RunConfig], tuned: Option<&Tuned>, cost: &Cost) -> Vec<f64> {
    set.iter()
        .map(|c| match tuned {
            Some(t) => fly(&with_tuned(c, t), cost).cost,
            None => fly(c, cost).cost,
        })
        .collect()
}

/// Tunes one controller (unit of either campaign); `progress` advances by one per
/// evaluation.
fn tune_unit(
    spec: &TuneSpec,
    b: &Bases,
    kind: &str,
    alpha_fixed: Option<f64>,
    progress: &Progress,
) -> anyhow::Result<TuneUnit> {
    let fix = |mut c: RunConfig| {
        if let Some(a) = alpha_fixed {
            c.controller.fo.alpha = a;
        }
        c
    };
    let train: Vec<RunConfig> = flights(spec, b, kind, stream::TRAIN, spec.train)
        .into_iter()
        .map(fix)
        .collect();
    let hold: Vec<RunConfig> = flights(spec, b, kind, stream::HOLDOUT, spec.holdout)
        .into_iter()
        .map(fix)
        .collect();
    let free_alpha = alpha_fixed.is_none();
    let base_ctrl = train[0].controller.clone();
    let start = to_params(&base_ctrl, free_alpha);
    let cost = spec.cost;
    let objective = |x: &cmaes::DVector<f64>| -> f64 {
        let t = from_params(&base_ctrl, x.as_slice(), free_alpha);
        let v = cost_on(&train, Some(&t), &cost);
        progress.inc(1);
        v.iter().sum::<f64>() / v.len() as f64
    };
    let train_rule = {
        let v: Vec<f64> = train.par_iter().map(|c| fly(c, &cost).cost).collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let opt_seed = derive_seed(spec.seed, stream::OPTIMIZER, 0);
    let mut cma = cmaes::CMAESOptions::new(start.clone(), spec.sigma)
        .population_size(spec.population)
        .max_function_evals(spec.budget)
        .tol_fun(0.0)
        .tol_fun_hist(0.0)
        .seed(opt_seed)
        .build(objective)
        .map_err(|e| anyhow::anyhow!("CMA-ES options: {e:?}"))?;
    let _ = cma.run_parallel();
    let evaluations = cma.function_evals();
    let (best, train_best) = match cma.overall_best_individual() {
        Some(ind) if ind.value < train_rule => (ind.point.as_slice().to_vec(), ind.value),
        _ => (start.clone(), train_rule),
    };
    let gains = from_params(&base_ctrl, &best, free_alpha);
    let (rule_h, tuned_h): (Vec<f64>, Vec<f64>) = hold
        .par_iter()
        .map(|c| (fly(c, &cost).cost, fly(&with_tuned(c, &gains), &cost).cost))
        .unzip();
    let failed = |v: &[f64]| v.iter().filter(|&&c| c >= cost.failure_penalty).count();
    let diff: Vec<f64> = tuned_h.iter().zip(&rule_h).map(|(t, r)| t - r).collect();
    // The built-in families keep the bootstrap streams they always had.
    let stream_of = ControllerKind::parse(kind).map_or_else(
        || 100 + spec.controllers.iter().position(|c| c == kind).unwrap_or(0) as u64,
        |k| k as u64,
    );
    let bs = derive_seed(spec.seed, stream::BOOTSTRAP, stream_of);
    Ok(TuneUnit {
        controller: kind.to_string(),
        alpha_fixed,
        params: param_names(&base_ctrl, free_alpha),
        start,
        best,
        evaluations,
        train_rule,
        train_tuned: train_best,
        holdout_rule: summarize(&rule_h, bs),
        holdout_tuned: summarize(&tuned_h, bs),
        holdout_diff: summarize(&diff, bs),
        holdout_failed_rule: failed(&rule_h),
        holdout_failed_tuned: failed(&tuned_h),
        gains,
    })
}

/// The final tune result (`tune.json`).
#[derive(Debug, Serialize, Deserialize)]
pub struct TuneResult {
    /// The campaign.
    pub spec: TuneSpec,
    /// One entry per controller.
    pub controllers: Vec<TuneUnit>,
}

/// Runs `rig tune`.
pub fn main(a: TuneArgs) -> anyhow::Result<()> {
    crate::campaign::init_threads(a.campaign.threads)?;
    let kinds = a.tune.controllers.clone();
    if kinds.contains(&LawChoice::Builtin(ControllerKind::OpenLoop)) {
        anyhow::bail!("open-loop has no gains to tune");
    }
    let (spec, b) = make_spec(&a.flight, &a.tune, a.campaign.seed, &kinds, &[])?;
    let range = a
        .campaign
        .shard
        .map_or(0..kinds.len(), |s| s.range(kinds.len()));
    let mut units = Vec::new();
    let n = range.len();
    let progress = Progress::new((n * spec.budget) as u64, a.campaign.output.json);
    for (j, i) in range.enumerate() {
        progress.println(format!(
            "tuning {} ({} evaluations)",
            kinds[i].as_str(),
            spec.budget
        ));
        progress.set_message(format!("tuning {} ({}/{n})", kinds[i].as_str(), j + 1));
        units.push((i, tune_unit(&spec, &b, kinds[i].as_str(), None, &progress)?));
        progress.set_position(((j + 1) * spec.budget) as u64);
    }
    progress.finish();
    if let Some(s) = a.campaign.shard {
        let p = write_shard(&a.campaign.output.out, KIND, &spec, s, kinds.len(), units)?;
        println!("{}", p.display());
        return Ok(());
    }
    finish(
        &spec,
        units.into_iter().map(|u| u.1).collect(),
        &a.campaign.output,
    )
}

/// The tuned-gains config file: `rig sim|compare|run --config tuned.toml`.
pub fn tuned_toml(spec: &TuneSpec, units: &[TuneUnit]) -> anyhow::Result<String> {
    #[derive(Serialize)]
    struct Airframe<'a> {
        preset: &'a str,
    }
    #[derive(Serialize)]
    struct Plugin<'a> {
        name: &'a str,
        params: &'a BTreeMap<String, f64>,
    }
    #[derive(Serialize)]
    struct Controller<'a> {
        tuned: BTreeMap<ControllerKind, TunedGains>,
        #[serde(skip_serializing_if = "Option::is_none")]
        plugin: Option<Plugin<'a>>,
    }
    #[derive(Serialize)]
    struct File<'a> {
        airframe: Airframe<'a>,
        controller: Controller<'a>,
    }
    let f = File {
        airframe: Airframe {
            preset: &spec.airframe,
        },
        controller: Controller {
            tuned: units
                .iter()
                .filter_map(|u| match (ControllerKind::parse(&u.controller), &u.gains) {
                    (Some(k), Tuned::Gains(g)) => Some((k, *g)),
                    _ => None,
                })
                .collect(),
            plugin: units.iter().find_map(|u| match &u.gains {
                Tuned::Params(p) => Some(Plugin {
                    name: &u.controller,
                    params: p,
                }),
                Tuned::Gains(_) => None,
            }),
        },
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Tuned by `rig tune` (CMA-ES, {} evaluations per controller, population {}, seed {}),\n\
         # on {} x {} training flights per evaluation ({}), cost sum IAE(x,y,z,psi) + {} E.\n\
         # Use: rig sim|compare|run --config this-file.toml",
        spec.budget,
        spec.population,
        spec.seed,
        spec.scenarios.join(","),
        spec.train,
        if spec.distributions == Distributions::nominal() {
            "nominal"
        } else {
            "Monte Carlo distributions"
        },
        spec.cost.lambda
    );
    s.push_str(&toml::to_string(&f)?);
    Ok(s)
}

fn table(units: &[TuneUnit]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<8}{:>7} {:>12} {:>12} {:>26} {:>26} {:>28} {:>8}",
        "ctrl",
        "evals",
        "train rule",
        "train tuned",
        "held-out rule [CI]",
        "held-out tuned [CI]",
        "tuned - rule [CI]",
        "failed"
    );
    for u in units {
        let ci = |m: &Summary| format!("{} [{}, {}]", f4(m.mean), f4(m.ci_lo), f4(m.ci_hi));
        let label = match u.alpha_fixed {
            Some(a) => format!("a={a}"),
            None => u.controller.as_str().into(),
        };
        let _ = writeln!(
            s,
            "{:<8}{:>7} {:>12} {:>12} {:>26} {:>26} {:>28} {:>8}",
            label,
            u.evaluations,
            f4(u.train_rule),
            f4(u.train_tuned),
            ci(&u.holdout_rule),
            ci(&u.holdout_tuned),
            ci(&u.holdout_diff),
            format!("{}/{}", u.holdout_failed_rule, u.holdout_failed_tuned)
        );
        match &u.gains {
            Tuned::Gains(g) => {
                if let Some(a) = g.alpha {
                    let _ = writeln!(s, "{:<8}tuned alpha = {a:.4}", "");
                }
            }
            Tuned::Params(p) => {
                let list: Vec<String> = p.iter().map(|(k, v)| format!("{k} = {v:.4}")).collect();
                let _ = writeln!(s, "{:<8}tuned {}", "", list.join(", "));
            }
        }
    }
    s
}

fn write_out(out: &Path, stem: &str, json: &str, text: &str) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    crate::output::write_atomic(&out.join(format!("{stem}.json")), json.as_bytes())?;
    crate::output::write_atomic(&out.join(format!("{stem}.txt")), text.as_bytes())?;
    Ok(())
}

/// Writes `tune.json`, `tune.txt` and `tuned.toml` from all units.
pub fn finish(spec: &TuneSpec, units: Vec<TuneUnit>, o: &Finish) -> anyhow::Result<()> {
    let toml_text = tuned_toml(spec, &units)?;
    let text = table(&units);
    let r = TuneResult {
        spec: spec.clone(),
        controllers: units,
    };
    let json = serde_json::to_string_pretty(&r)?;
    write_out(&o.out, "tune", &json, &text)?;
    crate::output::write_atomic(&o.out.join("tuned.toml"), toml_text.as_bytes())?;
    o.print(&json, &text, "tuned gains", &o.out.join("tuned.toml"));
    Ok(())
}

/// `sweep-alpha --tuned`: FOBSMC re-tuned at each alpha.
pub fn sweep_main(
    flight: &FlightOptions,
    alphas: &[f64],
    t: &TuneOptions,
    c: &CampaignOptions,
) -> anyhow::Result<()> {
    crate::campaign::init_threads(c.threads)?;
    for &a in alphas {
        if !(a > 0.0 && a < 1.0) {
            anyhow::bail!("alpha {a} is outside (0, 1)");
        }
    }
    let kinds = [LawChoice::Builtin(ControllerKind::Fobsmc)];
    let (spec, b) = make_spec(flight, t, c.seed, &kinds, alphas)?;
    let range = c.shard.map_or(0..alphas.len(), |s| s.range(alphas.len()));
    let mut units = Vec::new();
    let n = range.len();
    let progress = Progress::new((n * spec.budget) as u64, c.output.json);
    for (j, i) in range.enumerate() {
        progress.println(format!("tuning fobsmc at alpha = {}", alphas[i]));
        progress.set_message(format!("alpha {} ({}/{n})", alphas[i], j + 1));
        let fixed = Some(alphas[i]);
        units.push((
            i,
            tune_unit(&spec, &b, ControllerKind::Fobsmc.as_str(), fixed, &progress)?,
        ));
        progress.set_position(((j + 1) * spec.budget) as u64);
    }
    progress.finish();
    if let Some(s) = c.shard {
        let p = write_shard(&c.output.out, SWEEP_KIND, &spec, s, alphas.len(), units)?;
        println!("{}", p.display());
        return Ok(());
    }
    finish_sweep(&spec, units.into_iter().map(|u| u.1).collect(), &c.output)
}

/// Writes `sweep-alpha-tuned.{json,txt}` and the cost-against-alpha plot.
pub fn finish_sweep(spec: &TuneSpec, units: Vec<TuneUnit>, o: &Finish) -> anyhow::Result<()> {
    let mut text = String::from(
        "FOBSMC re-tuned at each alpha (held-out cost, 95 % bootstrap CI of the mean)\n",
    );
    text.push_str(&table(&units));
    text.push_str(&format!(
        "beside it, {}\n",
        crate::report::plot::campaign::FIGURE4_CLAIM
    ));
    let pts: Vec<(f64, Summary)> = units
        .iter()
        .map(|u| (u.alpha_fixed.unwrap_or(f64::NAN), u.holdout_tuned))
        .collect();
    let r = TuneResult {
        spec: spec.clone(),
        controllers: units,
    };
    let json = serde_json::to_string_pretty(&r)?;
    write_out(&o.out, SWEEP_KIND, &json, &text)?;
    if o.plots() {
        crate::report::plot::campaign::cost_vs_alpha(
            &o.out,
            &format!(
                "FOBSMC re-tuned per alpha, {} / {}",
                spec.scenarios.join(","),
                spec.airframe
            ),
            &pts,
        )?;
    }
    o.print(&json, &text, "output", &o.out);
    Ok(())
}
