//! The command line of `rig` as clap parses it: no command runs, no process starts.

use crate::cli::{ControllerChoice, OutputOptions};
use crate::{run, Cli, Cmd};
use clap::error::ErrorKind;
use clap::CommandFactory;
use clap::Parser;
use quadrig::control::ControllerKind;
use quadrig_runtime::{Mode, Role};
use std::path::PathBuf;

fn parse(args: &[&str]) -> Result<Cmd, clap::Error> {
    Cli::try_parse_from(std::iter::once("rig").chain(args.iter().copied())).map(|c| c.cmd)
}

fn run_args(args: &[&str]) -> run::RunArgs {
    let mut all = vec!["run"];
    all.extend_from_slice(args);
    match parse(&all) {
        Ok(Cmd::Run(a)) => a,
        other => panic!("{all:?}: {other:?}"),
    }
}

/// The error clap gives for `args`, with its kind and rendered text.
fn refused(args: &[&str]) -> (ErrorKind, String) {
    match parse(args) {
        Ok(c) => panic!("{args:?} was accepted: {c:?}"),
        Err(e) => (e.kind(), e.render().to_string()),
    }
}

#[test]
fn the_command_line_is_well_formed() {
    Cli::command().debug_assert();
}

#[test]
fn a_bare_rig_prints_the_short_usage_and_exits_2() {
    let e = parse(&[]).expect_err("a bare rig parses to no command");
    assert_eq!(
        e.kind(),
        ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
    );
    assert_eq!(e.exit_code(), 2);
    assert!(e.use_stderr());
    let text = e.render().to_string();
    for s in [
        "Commands:",
        "  sim ",
        "  run ",
        "  montecarlo ",
        "  clean ",
        "First flight: `rig run`",
        "`rig sim`",
    ] {
        assert!(text.contains(s), "usage lacks `{s}`:\n{text}");
    }
    // One line per subcommand.
    let run_line = text.lines().find(|l| l.starts_with("  run ")).unwrap();
    assert!(!run_line.contains("With no options"), "{run_line}");
}

#[test]
fn a_wrong_choice_is_refused_naming_the_flag_and_the_values() {
    for (args, flag, values) in [
        (
            &["run", "--sched", "rr"][..],
            "--sched",
            "auto, fifo, other",
        ),
        (
            &["run", "--mode", "fast"],
            "--mode",
            "realtime, lockstep, event",
        ),
        (
            &["run", "--controller", "Not A Law"],
            "--controller",
            "bc, smc, bsmc, fobsmc, pid, open-loop",
        ),
        (
            &["run", "--plant", "gazebo"],
            "--plant",
            "sim, px4-mavlink, ardupilot-json, native",
        ),
        (
            &["run", "--inject-into", "all"],
            "--inject-into",
            "plant, ctrl, mixer",
        ),
        (
            &["sim", "--fo-method", "caputo"],
            "--fo-method",
            "oustaloup, gl, gl-full",
        ),
        (
            &["sim", "--airframe", "jumbo"],
            "--airframe",
            "paper, hummingbird, rotorpy-hummingbird, rotorpy-crazyflie",
        ),
        (
            &["bench", "--schedulers", "other,rr"],
            "--schedulers",
            "other, fifo",
        ),
        (&["bench", "--load", "busy"], "--load", "idle, stress"),
        (
            &["bench", "--bridges", "sim"],
            "--bridges",
            "native, px4-mavlink, ardupilot-json",
        ),
        (&["probe", "--policy", "rr"], "--policy", "fifo, other"),
        (
            &["tune", "--out", "d", "--controllers", "pid,Open Loop"],
            "--controllers",
            "bc, smc, bsmc, fobsmc, pid, open-loop",
        ),
    ] {
        let (kind, text) = refused(args);
        // A list of possible values refuses as InvalidValue; a controller name (built-in
        // or any well-formed plug-in name) as ValueValidation.
        assert!(
            matches!(kind, ErrorKind::InvalidValue | ErrorKind::ValueValidation),
            "{args:?}: {kind:?} {text}"
        );
        assert!(
            text.contains(flag) && text.contains(values),
            "{args:?}: the error does not name {flag} and {values}:\n{text}"
        );
    }
    // A scenario is a built-in name or a TOML file.
    let (_, text) = refused(&["sim", "--scenario", "loop-the-loop"]);
    assert!(text.contains("--scenario") && text.contains("fixed-point, spiral"));
}

#[test]
fn lists_are_checked_at_parse_time_naming_the_flag_and_the_range() {
    for (args, must_say) in [
        (&["--prio", "0,79,78"][..], &["--prio", "1..=99"][..]),
        (&["--prio", "80,79"], &["--prio", "P,C,M"]),
        (&["--prio", "80,79,x"], &["--prio", "`x`"]),
        (
            &["--cpus", "-,100000,-"],
            &["--cpus", "`100000`", "may use"],
        ),
        (&["--cpus", "-,-"], &["--cpus", "P,C,M"]),
        (&["--phases", "0.5"], &["--phases", "C,M"]),
        (&["--phases", "0.3,1.5"], &["--phases", "(0, 1)"]),
        (&["--phases", "0.3,-5us"], &["--phases", "microseconds > 0"]),
        (&["--exit-after", "ctrl"], &["--exit-after", "ROLE:N"]),
        (
            &["--exit-after", "all:3"],
            &["--exit-after", "plant, ctrl, mixer"],
        ),
    ] {
        let mut all = vec!["run"];
        all.extend_from_slice(args);
        let (kind, text) = refused(&all);
        assert_eq!(kind, ErrorKind::ValueValidation, "{args:?}: {text}");
        for s in must_say {
            assert!(text.contains(s), "{args:?}: the error lacks `{s}`:\n{text}");
        }
    }
}

#[test]
fn typed_options_reach_the_run_as_domain_values() {
    let cpu = quadrig_runtime::sched::last_allowed_cpu().expect("an allowed CPU");
    let cpus = format!("{cpu},-,{cpu}");
    let a = run_args(&[
        "--mode",
        "event",
        "--sched",
        "other",
        "--prio",
        "90,-,70",
        "--cpus",
        &cpus,
        "--phases",
        "0.25,600us",
        "--inject-into",
        "mixer",
        "--exit-after",
        "plant:5",
        "--plant",
        "native",
        "--controller",
        "pid",
    ]);
    assert_eq!(a.mode, Some(Mode::Event));
    assert_eq!(a.sched, Some(run::Scheduling::Other));
    assert_eq!(a.prio, Some([Some(90), None, Some(70)]));
    assert_eq!(a.cpus, Some([Some(cpu), None, Some(cpu)]));
    assert_eq!(
        a.phases,
        Some(run::Phases {
            c: run::Phase::Fraction(0.25),
            m: run::Phase::Micros(600.0),
        })
    );
    assert_eq!(a.inject_into, Some(Role::Mixer));
    assert_eq!(a.exit_after, Some((Role::Plant, 5)));
    assert_eq!(a.plant, Some(quadrig_bridge::BackendKind::Native));
    assert_eq!(
        a.controller,
        ControllerChoice::closed_loop(ControllerKind::Pid)
    );
}

#[test]
fn a_bare_rig_run_is_the_default_run() {
    let a = run_args(&[]);
    let d = run::RunArgs::default();
    assert_eq!(a.output, d.output);
    assert_eq!(a.output.out, PathBuf::from("runs"));
    assert_eq!(a.controller, d.controller);
    assert_eq!((a.mode, a.sched, a.prio, a.cpus), (None, None, None, None));
    assert_eq!((a.phases, a.plant), (None, None));
}

#[test]
fn every_fresh_run_directory_has_the_same_root_by_default() {
    // Read from the declared argument, not from the rendered help, whose wrapping
    // depends on the terminal's width.
    let cli = Cli::command();
    for cmd in ["sim", "compare", "sweep-alpha", "run", "bench"] {
        let sub = cli.find_subcommand(cmd).expect(cmd);
        let out = sub
            .get_arguments()
            .find(|a| a.get_long() == Some("out"))
            .unwrap_or_else(|| panic!("{cmd} has no --out"));
        let defaults: Vec<String> = out
            .get_default_values()
            .iter()
            .map(|v| v.to_string_lossy().into_owned())
            .collect();
        assert_eq!(defaults, ["runs"], "{cmd}");
    }
    assert_eq!(OutputOptions::default().out, PathBuf::from("runs"));
}

#[test]
fn campaigns_need_their_output_directory() {
    for args in [
        &["tune"][..],
        &["montecarlo"],
        &["merge", "a.json"],
        &["sweep-alpha", "--tuned"],
    ] {
        let (kind, text) = refused(args);
        assert_eq!(kind, ErrorKind::MissingRequiredArgument, "{args:?}: {text}");
        assert!(text.contains("--out <DIR>"), "{args:?}: {text}");
    }
    for args in [
        &["tune", "--out", "d"][..],
        &["montecarlo", "--out", "d"],
        &["merge", "--out", "d", "a.json"],
        &["sweep-alpha", "--tuned", "--out", "d"],
        &["sweep-alpha"],
    ] {
        assert!(parse(args).is_ok(), "{args:?} was refused");
    }
}

#[test]
fn shared_flags_have_one_help_text() {
    let mut cmd = Cli::command();
    let mut seen: std::collections::BTreeMap<&str, (String, String)> = Default::default();
    for sub in [
        "sim",
        "compare",
        "sweep-alpha",
        "run",
        "bench",
        "tune",
        "montecarlo",
    ] {
        let sc = cmd.find_subcommand_mut(sub).expect(sub);
        for id in [
            "out",
            "json",
            "no_plots",
            "controller",
            "motor_speeds",
            "seed",
        ] {
            let Some(arg) = sc.get_arguments().find(|a| a.get_id() == id) else {
                continue;
            };
            let help = arg.get_help().map(|h| h.to_string()).unwrap_or_default();
            match seen.get(id) {
                Some((first, h)) => {
                    assert_eq!(h, &help, "--{id}: {sub} and {first} differ")
                }
                None => {
                    seen.insert(id, (sub.to_string(), help));
                }
            }
        }
    }
    assert_eq!(seen.len(), 6, "{seen:?}");
}

/// A well-formed name that no law is registered under parses (a `--ctrl-bin` program may
/// know it), and is refused where the rig would fly it in process, naming it and the
/// built-in controllers.
#[test]
fn an_unregistered_plugin_is_refused_where_it_would_fly() {
    let cli = crate::Cli::try_parse_from(["rig", "sim", "--controller", "lqr"]).expect("parses");
    let crate::Cmd::Sim(a) = cli.cmd else {
        panic!("not sim")
    };
    let e = crate::sim::main(a).unwrap_err().to_string();
    assert!(
        e.contains("no controller `lqr`") && e.contains("bc, smc, bsmc, fobsmc, pid, open-loop"),
        "{e}"
    );
}
