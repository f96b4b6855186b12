//! The paper's Table 2, and the tables that put our measurements beside it.

use super::table::{secs_or_never, status_name};
use quadrig::control::wrap_angle;
use quadrig::sim::MetricsReport;
use quadrig::telemetry::TelemetryRow;
use std::fmt::Write as _;

/// One cell group of Table 2: `(IAE, ISE, t_s)`.
pub type Table2Cell = (f64, f64, f64);

/// Table 2 of the paper (fixed-point flight): per algorithm, per channel (x, y, z, psi).
/// PID is not in the paper.
pub const TABLE2: [(&str, [Table2Cell; 4]); 4] = [
    (
        "bc",
        [
            (3.8451, 2.4223, 1.0139),
            (1.9226, 0.6055, 1.0136),
            (2.1432, 0.4113, 1.8251),
            (0.3846, 0.0242, 1.0137),
        ],
    ),
    (
        "smc",
        [
            (5.3335, 2.9783, 1.6957),
            (2.6672, 0.7445, 1.6961),
            (3.5794, 0.6110, 3.7176),
            (0.5082, 0.0258, 1.7606),
        ],
    ),
    (
        "bsmc",
        [
            (3.3318, 2.0825, 0.8925),
            (1.6656, 0.5205, 0.8923),
            (0.8816, 0.1622, 0.8161),
            (0.2212, 0.0138, 0.5899),
        ],
    ),
    (
        "fobsmc",
        [
            (0.4321, 0.2410, 0.1350),
            (0.1754, 0.0495, 0.1349),
            (0.1051, 0.0187, 0.3495),
            (0.0432, 0.0024, 0.1460),
        ],
    ),
];

/// A Table-2-style comparison: IAE, ISE, t_s per channel, peak thrust and saturation, with
/// the paper's values beside ours for the fixed-point flight (on any airframe: the header
/// names the one flown).
pub fn comparison_table(ms: &[&MetricsReport]) -> String {
    let with_paper = ms.first().is_some_and(|m| m.scenario == "fixed-point");
    let mut s = String::new();
    if let Some(m) = ms.first() {
        let _ = writeln!(
            s,
            "{} on {}, {} Hz, {} s; fo {} alpha={} (window {}, band {:?}, N {})",
            m.scenario,
            m.airframe,
            m.rate_hz,
            m.duration_s,
            m.fo.method,
            m.fo.alpha,
            m.fo.window,
            m.fo.band,
            m.fo.n
        );
    }
    let _ = write!(
        s,
        "{:<8}{:<6}{:>10}{:>10}{:>9}",
        "algo", "chan", "IAE", "ISE", "t_s"
    );
    if with_paper {
        let _ = write!(s, " |{:>9}{:>9}{:>8}", "paper IAE", "ISE", "t_s");
    }
    let _ = writeln!(s);
    for m in ms {
        let paper = TABLE2.iter().find(|p| p.0 == m.controller);
        let c = &m.channels;
        for (i, (name, ch)) in [("x", &c.x), ("y", &c.y), ("z", &c.z), ("psi", &c.psi)]
            .into_iter()
            .enumerate()
        {
            let _ = write!(
                s,
                "{:<8}{:<6}{:>10.4}{:>10.4}{:>9}",
                if i == 0 { &m.controller } else { "" },
                name,
                ch.iae,
                ch.ise,
                secs_or_never(ch.settling_s)
            );
            if let (true, Some(p)) = (with_paper, paper) {
                let (iae, ise, t) = p.1[i];
                let _ = write!(s, " |{iae:>9.4}{ise:>9.4}{t:>8.4}");
            } else if with_paper {
                let _ = write!(s, " |{:>9}{:>9}{:>8}", "-", "-", "-");
            }
            let _ = writeln!(s);
        }
        let st = status_name(m);
        let _ = writeln!(
            s,
            "{:<14}status {st}; U1 peak {:.2} N; torque peak [{:.2}, {:.2}, {:.2}] N m; saturated {:.2} %",
            "",
            m.effort.u1_peak,
            m.effort.torque_peak[0],
            m.effort.torque_peak[1],
            m.effort.torque_peak[2],
            100.0 * m.saturation_fraction
        );
    }
    s
}

/// The alpha study: yaw error metrics per alpha (the paper's Figure 4 as a table).
pub fn sweep_table(flights: &[(f64, &[TelemetryRow], &MetricsReport)]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>8}{:>12}{:>12}{:>14}{:>16}",
        "alpha", "psi IAE", "psi ISE", "max|e_psi|", "max|e_psi| t>5s"
    );
    for (alpha, rows, m) in flights {
        let err = |r: &TelemetryRow| wrap_angle(r.euler[2] - r.euler_ref[2]).abs();
        let max_all = rows.iter().map(err).fold(0.0, f64::max);
        let max_late = rows
            .iter()
            .filter(|r| r.t > 5.0)
            .map(err)
            .fold(0.0, f64::max);
        let _ = writeln!(
            s,
            "{alpha:>8}{:>12.5}{:>12.6}{max_all:>14.6}{max_late:>16.3e}",
            m.channels.psi.iae, m.channels.psi.ise
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::table::tests::flown;
    use quadrig::control::ControllerKind;

    #[test]
    fn a_fixed_point_comparison_puts_table_2_beside_ours() {
        let (bc, pid) = (flown(ControllerKind::Bc), flown(ControllerKind::Pid));
        let t = comparison_table(&[&bc, &pid]);
        let lines: Vec<&str> = t.lines().collect();
        assert!(
            lines[0].starts_with("fixed-point on paper, 1000 Hz, 0.5 s"),
            "{}",
            lines[0]
        );
        assert!(lines[1].starts_with("algo") && lines[1].contains(" |paper IAE"));
        assert!(
            lines[2].starts_with("bc      x ")
                && lines[2].ends_with(" |   3.8451   2.4223  1.0139")
        );
        assert!(lines[5].starts_with("        psi "));
        assert!(lines[6].contains("status ok; U1 peak"));
        // PID is not in the paper.
        assert!(lines[7].starts_with("pid") && lines[7].ends_with(" |        -        -       -"));
        assert_eq!(lines.len(), 2 + 2 * 5);
    }

    #[test]
    fn the_sweep_table_has_one_row_per_alpha() {
        let m = flown(ControllerKind::Fobsmc);
        let rows = [TelemetryRow {
            t: 6.0,
            euler: [0.0, 0.0, 0.25],
            ..Default::default()
        }];
        let t = sweep_table(&[(0.05, &rows[..], &m), (0.2, &[], &m)]);
        let lines: Vec<&str> = t.lines().collect();
        assert!(
            lines[0].trim_start().starts_with("alpha") && lines[0].ends_with("max|e_psi| t>5s")
        );
        let cols = |l: &str| l.split_whitespace().map(String::from).collect::<Vec<_>>();
        let (a, b) = (cols(lines[1]), cols(lines[2]));
        assert_eq!(
            (a[0].as_str(), a[3].as_str(), a[4].as_str()),
            ("0.05", "0.250000", "2.500e-1")
        );
        assert_eq!(
            (b[0].as_str(), b[3].as_str(), b[4].as_str()),
            ("0.2", "0.000000", "0.000e0")
        );
    }
}
