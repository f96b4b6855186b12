//! The metrics table of one flight (what `rig sim`, `rig run` and `rig report` print).

use quadrig::sim::MetricsReport;
use std::fmt::Write as _;

/// A settling time in seconds to 3 decimals, or `never`.
pub fn secs_or_never(v: Option<f64>) -> String {
    v.map_or_else(|| "never".into(), |s| format!("{s:.3}"))
}

/// A flight's status as its JSON names it (`ok`, `crashed`, ...).
pub fn status_name(m: &MetricsReport) -> String {
    serde_json::to_value(m.status)
        .ok()
        .and_then(|v| v.as_str().map(String::from))
        .unwrap_or_default()
}

/// A human-readable metrics table for one flight.
pub fn metrics_table(m: &MetricsReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} / {} / {} at {} Hz for {} s: status {}{}",
        m.scenario,
        m.controller,
        m.airframe,
        m.rate_hz,
        m.duration_s,
        status_name(m),
        m.status_reason
            .as_ref()
            .map_or(String::new(), |r| format!(" ({r})"))
    );
    let _ = writeln!(
        s,
        "fo: {} alpha={} window={} band={:?} N={}",
        m.fo.method, m.fo.alpha, m.fo.window, m.fo.band, m.fo.n
    );
    let _ = writeln!(
        s,
        "{:<8}{:>12}{:>12}{:>10}{:>12}{:>11}",
        "channel", "IAE", "ISE", "t_s (s)", "overshoot%", "band"
    );
    let c = &m.channels;
    for (name, ch) in [("x", &c.x), ("y", &c.y), ("z", &c.z), ("psi", &c.psi)] {
        let _ = writeln!(
            s,
            "{:<8}{:>12.4}{:>12.4}{:>10}{:>12.2}{:>11.4}",
            name,
            ch.iae,
            ch.ise,
            secs_or_never(ch.settling_s),
            ch.overshoot_pct,
            ch.band
        );
    }
    let e = &m.effort;
    let _ = writeln!(
        s,
        "U1 peak {:.3} N, rms {:.3} N; torque peak [{:.3}, {:.3}, {:.3}] N m, rms [{:.3}, {:.3}, {:.3}] N m",
        e.u1_peak, e.u1_rms, e.torque_peak[0], e.torque_peak[1], e.torque_peak[2], e.torque_rms[0], e.torque_rms[1], e.torque_rms[2]
    );
    let _ = writeln!(
        s,
        "chattering (TV of U2..U4) [{:.3}, {:.3}, {:.3}]; saturated {:.2} % of cycles (clamp max {:.3}, mean {:.3} of the w^2 range); {} cycles",
        e.chattering_tv[0],
        e.chattering_tv[1],
        e.chattering_tv[2],
        100.0 * m.saturation_fraction,
        m.clamp_depth.max,
        m.clamp_depth.mean,
        m.cycles
    );
    s
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use quadrig::control::ControllerKind;

    /// The metrics of a short fixed-point flight of `kind` on the paper's airframe,
    /// flown in process.
    pub(in crate::report) fn flown(kind: ControllerKind) -> MetricsReport {
        let cfg = crate::cli::FlightOptions {
            duration: Some(0.5),
            ..Default::default()
        }
        .resolve(Some(&crate::cli::LawChoice::Builtin(kind)), None)
        .unwrap();
        let f = quadrig::sim::simulate(&cfg);
        quadrig::sim::evaluate(&cfg, &f.rows, &f.final_state)
    }

    #[test]
    fn the_table_names_the_flight_then_one_row_per_channel() {
        let m = flown(ControllerKind::Bc);
        let t = metrics_table(&m);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(
            lines[0],
            format!(
                "fixed-point / bc / paper at 1000 Hz for 0.5 s: status {}",
                status_name(&m)
            )
        );
        assert!(
            lines[1].starts_with("fo: oustaloup alpha=0.01"),
            "{}",
            lines[1]
        );
        assert!(lines[2].starts_with("channel") && lines[2].contains("IAE"));
        for (line, name) in lines[3..7].iter().zip(["x", "y", "z", "psi"]) {
            assert!(line.starts_with(name), "{line}");
        }
        assert!(lines[7].starts_with("U1 peak") && lines[8].starts_with("chattering"));
        assert!(lines[8].ends_with(&format!("; {} cycles", m.cycles)));
        assert_eq!(status_name(&m), "ok");
    }

    #[test]
    fn settling_times_have_three_decimals_or_never() {
        assert_eq!(secs_or_never(Some(1.23456)), "1.235");
        assert_eq!(secs_or_never(None), "never");
    }
}
