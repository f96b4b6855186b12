//! MetricsAccumulator against closed forms on analytic error signals.

use quadrig::metrics::MetricsAccumulator;
use quadrig::telemetry::TelemetryRow;
use quadrig_msg::flags;
use std::f64::consts::PI;

const H: f64 = 1e-3;

fn refs() -> [String; 4] {
    ["x".into(), "y".into(), "z".into(), "psi".into()]
}

/// A row at tick k whose x error is `e` (reference 1 m, position 1 + e).
fn row_x(k: u64, e: f64) -> TelemetryRow {
    TelemetryRow {
        tick: k,
        t: k as f64 * H,
        pos: [1.0 + e, 0.0, 0.0],
        pos_ref: [1.0, 0.0, 0.0],
        ..Default::default()
    }
}

/// Feeds e(t_k), k = 0..=n, into the x channel.
fn accumulate(n: u64, band: f64, e: impl Fn(f64) -> f64) -> MetricsAccumulator {
    let mut acc = MetricsAccumulator::new(H, [band, 1.0, 1.0, 1.0]);
    for k in 0..=n {
        acc.push(&row_x(k, e(k as f64 * H)));
    }
    acc
}

#[test]
fn exponential_decay_iae_ise_settling() {
    let (e0, tau, n) = (2.0, 0.5, 5_000u64);
    let t_end = n as f64 * H;
    let band = 0.03 * e0;
    let acc = accumulate(n, band, |t| e0 * (-t / tau).exp());
    let [x, y, ..] = acc.channels(&refs());
    let iae = e0 * tau * (1.0 - (-t_end / tau).exp());
    let ise = e0 * e0 * tau / 2.0 * (1.0 - (-2.0 * t_end / tau).exp());
    // The trapezoid rule on a decaying exponential of time constant T over-estimates by
    // (h/T)^2/12 relative (leading term): T = tau for IAE (3.3e-7), tau/2 for ISE (1.3e-6).
    // Allow 1.5x that.
    let lead_iae = (H / tau).powi(2) / 12.0;
    let lead_ise = (2.0 * H / tau).powi(2) / 12.0;
    assert!(
        (x.iae / iae - 1.0).abs() < 1.5 * lead_iae,
        "IAE {} vs {iae}",
        x.iae
    );
    assert!(
        (x.ise / ise - 1.0).abs() < 1.5 * lead_ise,
        "ISE {} vs {ise}",
        x.ise
    );
    // Settling into the 3 % band: |e| = 0.03 e0 at t = tau ln(1/0.03). The accumulator
    // reports the step after the last one outside: within one step of the exact time.
    let ts = x.settling_s.expect("settles");
    let exact = tau * (1.0f64 / 0.03).ln();
    assert!((ts - exact).abs() <= H, "settling {ts} vs {exact}");
    assert!(
        ts >= exact,
        "settling {ts} reported before the crossing {exact}"
    );
    assert_eq!(x.band, band);
    // A monotone decay never overshoots.
    assert_eq!(x.overshoot_pct, 0.0);
    // The y channel had zero error throughout.
    assert_eq!(
        (y.iae, y.ise, y.settling_s, y.overshoot_pct),
        (0.0, 0.0, Some(0.0), 0.0)
    );
}

#[test]
fn never_settling_and_sign() {
    // A negative error that stays outside the band at the last row never settles; IAE sees |e|.
    let acc = accumulate(1_000, 0.1, |t| -(1.0 + t));
    let [x, ..] = acc.channels(&refs());
    assert_eq!(x.settling_s, None);
    let t = 1.0;
    assert!((x.iae - (t + t * t / 2.0)).abs() < 1e-9, "IAE {}", x.iae);
    let ise = ((1.0 + t).powi(3) - 1.0) / 3.0;
    assert!((x.ise - ise).abs() < 1e-6, "ISE {} vs {ise}", x.ise);
}

#[test]
fn damped_cosine_overshoot() {
    // e = e0 exp(-z t) cos(w t). The largest error past the reference (opposite sign to e0)
    // is at the first trough: tan(w t1) = -z/w, t1 = (pi - atan(z/w)) / w, where
    // -e = e0 exp(-z t1) w / sqrt(w^2 + z^2).
    let (e0, z, w) = (3.0, 0.8, 4.0);
    let acc = accumulate(6_000, 0.03 * e0, |t| e0 * (-z * t).exp() * (w * t).cos());
    let [x, ..] = acc.channels(&refs());
    let t1 = (PI - (z / w).atan()) / w;
    let peak = (-z * t1).exp() * w / (w * w + z * z).sqrt();
    let want = 100.0 * peak;
    // Sampling misses the extremum by at most h/2: relative error ~ (w h)^2 / 8 = 2e-6.
    assert!(
        (x.overshoot_pct - want).abs() < 1e-5 * want,
        "overshoot {} % vs {want} %",
        x.overshoot_pct
    );
    // It leaves the band for the last time on an envelope peak: before e0 exp(-z t) < band.
    let ts = x.settling_s.expect("settles");
    assert!(ts < (1.0f64 / 0.03).ln() / z + H, "settling {ts}");
    assert!(ts > 2.0, "settling {ts} too early");
}

#[test]
fn effort_of_sines() {
    // U1 = 10 + 2 sin(2 pi t), U2 = 3 sin(2 pi t) over exactly 4 periods sampled at 1 kHz
    // (N = 4000 rows, t = 0 .. 3.999): samples hit the peaks (t = 0.25, 0.75, ...), so
    // peak |U2| = 3 and peak U1 = 12 exactly; the discrete mean of sin^2 over whole periods is
    // 1/2, so RMS(U2) = 3/sqrt(2) and RMS(U1) = sqrt(100 + 2). The total variation of U2
    // (monotone between the sampled peaks) is 4 * 4 * 3 = 48 less the last step not taken,
    // from t = 3.999 to 4: 48 - 3 sin(2 pi h). U3 alternates
    // +-0.5 every row (chattering): TV = 1 * (N - 1). U4 = 0.
    let n = 4_000u64;
    let mut acc = MetricsAccumulator::new(H, [1.0; 4]);
    for k in 0..n {
        let t = k as f64 * H;
        let s = (2.0 * PI * t).sin();
        let u3 = if k % 2 == 0 { 0.5 } else { -0.5 };
        acc.push(&TelemetryRow {
            tick: k,
            t,
            wrench: [10.0 + 2.0 * s, 3.0 * s, u3, 0.0],
            ..Default::default()
        });
    }
    let ef = acc.effort();
    let eps = 1e-9;
    assert!((ef.u1_peak - 12.0).abs() < eps, "U1 peak {}", ef.u1_peak);
    assert!(
        (ef.u1_rms - 102.0f64.sqrt()).abs() < eps,
        "U1 rms {}",
        ef.u1_rms
    );
    assert!((ef.torque_peak[0] - 3.0).abs() < eps);
    assert!(
        (ef.torque_rms[0] - 3.0 / 2.0f64.sqrt()).abs() < eps,
        "U2 rms {}",
        ef.torque_rms[0]
    );
    let tv = 48.0 - 3.0 * (2.0 * PI * H).sin();
    assert!(
        (ef.chattering_tv[0] - tv).abs() < 1e-9,
        "U2 TV {} vs {tv}",
        ef.chattering_tv[0]
    );
    assert_eq!(ef.torque_peak[1], 0.5);
    assert!((ef.torque_rms[1] - 0.5).abs() < eps);
    assert!(
        (ef.chattering_tv[1] - (n - 1) as f64).abs() < 1e-9,
        "U3 TV {}",
        ef.chattering_tv[1]
    );
    assert_eq!(
        (ef.torque_peak[2], ef.torque_rms[2], ef.chattering_tv[2]),
        (0.0, 0.0, 0.0)
    );
    assert_eq!(acc.rows(), n);
}

#[test]
fn saturation_fraction_and_clamp_depth() {
    // Every 4th row clamped, with depth 0.1 + 0.4 (k / 999): 250 clamped rows, fraction 1/4.
    // Depth max over clamped rows is at k = 996: 0.1 + 0.4 * 996/999; the mean over them is
    // 0.1 + 0.4 * mean(k)/999 with mean(k) = 498 (k = 0, 4, .., 996).
    let mut acc = MetricsAccumulator::new(H, [1.0; 4]);
    assert_eq!(acc.clamp_depth().mean, 0.0);
    for k in 0..1_000u64 {
        let sat = k.is_multiple_of(4);
        acc.push(&TelemetryRow {
            tick: k,
            flags: if sat {
                flags::SATURATED
            } else {
                flags::ON_GROUND
            },
            // Unclamped rows carry a depth too; it must not count.
            clamp_depth: if sat {
                0.1 + 0.4 * k as f64 / 999.0
            } else {
                0.9
            },
            ..Default::default()
        });
    }
    assert_eq!(acc.saturation_fraction(), 0.25);
    let cd = acc.clamp_depth();
    assert!(
        (cd.max - (0.1 + 0.4 * 996.0 / 999.0)).abs() < 1e-12,
        "max {}",
        cd.max
    );
    assert!(
        (cd.mean - (0.1 + 0.4 * 498.0 / 999.0)).abs() < 1e-12,
        "mean {}",
        cd.mean
    );
}

#[test]
fn yaw_error_is_wrapped() {
    // psi = pi - 0.1 against a reference of -pi + 0.1: the error is -0.2 rad, not 2 pi - 0.2.
    let mut acc = MetricsAccumulator::new(H, [1.0, 1.0, 1.0, 0.03]);
    for k in 0..=1_000u64 {
        acc.push(&TelemetryRow {
            tick: k,
            euler: [0.0, 0.0, PI - 0.1],
            euler_ref: [0.0, 0.0, -PI + 0.1],
            ..Default::default()
        });
    }
    let [.., psi] = acc.channels(&refs());
    assert!((psi.iae - 0.2).abs() < 1e-9, "psi IAE {}", psi.iae);
    assert!((psi.ise - 0.04).abs() < 1e-9);
}
