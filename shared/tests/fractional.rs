//! Fractional operators against analytic results (docs/equations.md, fractional operators).
//!
//! Reference formulas (Riemann-Liouville, zero pre-history, t > 0):
//! `D^a t = t^(1-a) / Gamma(2-a)` and `D^-a 1 = t^a / Gamma(1+a)`.

use quadrig::fractional::{FoMethod, FractionalOperator, GrunwaldLetnikov, Oustaloup};

const ALPHAS: [f64; 4] = [0.01, 0.1, 0.5, 0.9];
const H: f64 = 1e-3;
/// Samples t_0 = 0 .. t_N = 10 s.
const N: usize = 10_000;

/// Gamma function, Lanczos approximation (g = 7, 9 coefficients; ~1e-15 relative for x > 0.5),
/// with the reflection formula below 0.5.
fn gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    use std::f64::consts::PI;
    if x < 0.5 {
        return PI / ((PI * x).sin() * gamma(1.0 - x));
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    (2.0 * PI).sqrt() * t.powf(x + 0.5) * (-t).exp() * a
}

#[test]
fn gamma_is_right() {
    // Known values: Gamma(1) = Gamma(2) = 1, Gamma(5) = 24, Gamma(1/2) = sqrt(pi).
    assert!((gamma(1.0) - 1.0).abs() < 1e-14);
    assert!((gamma(2.0) - 1.0).abs() < 1e-14);
    assert!((gamma(5.0) - 24.0).abs() < 1e-12);
    assert!((gamma(0.5) - std::f64::consts::PI.sqrt()).abs() < 1e-14);
    assert!((gamma(1.5) - 0.5 * std::f64::consts::PI.sqrt()).abs() < 1e-14);
}

/// A test signal and its analytic transform.
type Case = (fn(f64) -> f64, Box<dyn Fn(f64) -> f64>);

/// The test signal and its analytic transform: order +a on f = t, order -a on f = 1.
fn case(order: f64) -> Case {
    if order > 0.0 {
        let g = gamma(2.0 - order);
        (|t| t, Box::new(move |t: f64| t.powf(1.0 - order) / g))
    } else {
        let a = -order;
        let g = gamma(1.0 + a);
        (|_| 1.0, Box::new(move |t: f64| t.powf(a) / g))
    }
}

/// Runs a GL operator of `order` with `window` over t_0..t_N and returns the outputs.
fn run_gl(order: f64, window: usize) -> Vec<f64> {
    let (f, _) = case(order);
    let mut op = FractionalOperator::Gl(GrunwaldLetnikov::new(order, H, window));
    (0..=N).map(|n| op.apply(f(n as f64 * H))).collect()
}

/// Largest relative error over t in [0.1, 10] s, and the relative error at t = 10 s.
fn rel_errors(order: f64, out: &[f64]) -> (f64, f64) {
    let (_, exact) = case(order);
    let mut worst: f64 = 0.0;
    for (n, y) in out.iter().enumerate().skip(100) {
        let e = exact(n as f64 * H);
        worst = worst.max((y - e).abs() / e.abs());
    }
    let e_end = exact(N as f64 * H);
    (worst, (out[N] - e_end).abs() / e_end.abs())
}

#[test]
fn gl_full_memory_matches_analytic() {
    // Full-memory GL is first order in h. On these two signals its relative error at t = n h
    // is, to leading order, |r| (1 - r) / (2 n) = |r| (1 - r) h / (2 t) (r = +a on t: a(1-a);
    // r = -a on 1: a(1+a)); e.g. for the integral of 1 the GL sum is
    // Gamma(n+1+a) / (Gamma(1+a) Gamma(n+1)) h^a = t^a/Gamma(1+a) (1 + a(1+a)/(2n) + ...).
    // Measured worst relative errors over t in [0.1, 10] s at h = 1e-3 (order +a / -a):
    //   alpha 0.01: 4.9e-5 / 5.0e-5;  0.1: 4.5e-4 / 5.5e-4;
    //   alpha 0.5:  1.25e-3 / 3.7e-3; 0.9: 4.5e-4 / 8.5e-3,
    // exactly that term at t = 0.1 s. The test bounds the error at every t >= 0.1 s by 1.2x
    // the leading term (plus 1e-12 for rounding), and at t = 10 s it must be 100x smaller.
    // Wrong weights, a wrong scale h^-r or a lost history give errors of order one.
    for &a in &ALPHAS {
        for order in [a, -a] {
            let out = run_gl(order, N + 2);
            let (_, exact) = case(order);
            let lead = |t: f64| order.abs() * (1.0 - order) * H / (2.0 * t);
            for (n, y) in out.iter().enumerate().skip(100) {
                let t = n as f64 * H;
                let e = exact(t);
                let rel = (y - e).abs() / e;
                assert!(
                    rel.is_finite() && rel <= 1.2 * lead(t) + 1e-12,
                    "order {order} at t = {t}: rel err {rel:e}, bound {:e}",
                    1.2 * lead(t)
                );
            }
            let (worst, end) = rel_errors(order, &out);
            eprintln!("GL full order {order:+}: worst rel err {worst:.3e} (leading term at 0.1 s {:.3e}), at 10 s {end:.3e}", lead(0.1));
            assert!(
                end <= 1.2 * lead(10.0) + 1e-12,
                "order {order} at 10 s: {end:e}"
            );
        }
    }
}

#[test]
fn gl_short_memory_converges_to_full() {
    // Error at t = 10 s must decrease strictly as the window grows; L = 10001 covers all
    // 10001 samples, i.e. it is the full-memory operator.
    for &a in &ALPHAS {
        for order in [a, -a] {
            let (_, exact) = case(order);
            let e_end = exact(N as f64 * H);
            let errs: Vec<f64> = [100, 1000, 5000, 10_001]
                .iter()
                .map(|&l| (run_gl(order, l)[N] - e_end).abs() / e_end)
                .collect();
            eprintln!(
                "GL order {order:+}: rel err at 10 s for L = 100, 1000, 5000, 10001: {errs:?}"
            );
            for w in errs.windows(2) {
                assert!(w[1] < w[0], "order {order}: not decreasing: {errs:?}");
            }
        }
    }
}

/// Magnitude and phase errors of the discrete Oustaloup filter against (jw)^r over
/// w in [1e-2, 1e2] rad/s (the default band [1e-3, 1e3] less a decade at each edge).
fn oustaloup_errors(order: f64, h: f64) -> (f64, f64) {
    let o = Oustaloup::new(order, h, [1e-3, 1e3], 5);
    let (mut mag, mut ph): (f64, f64) = (0.0, 0.0);
    for i in 0..=400 {
        let w = 10f64.powf(-2.0 + 4.0 * i as f64 / 400.0);
        let (re, im) = o.response(w, h);
        let m = (re * re + im * im).sqrt();
        mag = mag.max((m / w.powf(order) - 1.0).abs());
        let p = im.atan2(re).to_degrees();
        ph = ph.max((p - 90.0 * order).abs());
    }
    (mag, ph)
}

#[test]
fn oustaloup_response_matches_power_law_inside_band() {
    // Measured at h = 1e-3 over 401 log-spaced points (worst relative magnitude error, worst
    // phase error in degrees), the same for both signs of the order:
    //   alpha 0.01: 6.0e-5, 0.054 deg;  0.1: 6.0e-4, 0.54 deg;
    //   alpha 0.5:  2.7e-3, 2.75 deg;   0.9: 4.5e-3, 5.09 deg.
    // (docs/equations.md, fractional operators, quotes these measured figures.) The
    // worst points are at the ends of [1e-2, 1e2], where the edge roll-off begins. Bounds:
    // measured values with about 20 % margin, so a change of poles, zeros, gain or of the
    // discretisation shows up.
    let bounds = [
        (0.01, 7.5e-5, 0.07),
        (0.1, 7.5e-4, 0.65),
        (0.5, 3.3e-3, 3.3),
        (0.9, 5.5e-3, 6.0),
    ];
    for (a, tol_mag, tol_ph) in bounds {
        for order in [a, -a] {
            let (mag, ph) = oustaloup_errors(order, H);
            eprintln!("Oustaloup order {order:+}: |H| rel err {mag:.3e} (tol {tol_mag:.1e}), phase err {ph:.3} deg (tol {tol_ph})");
            assert!(mag < tol_mag, "order {order}: magnitude error {mag:e}");
            assert!(ph < tol_ph, "order {order}: phase error {ph} deg");
        }
    }
}

#[test]
fn oustaloup_poor_near_band_edges() {
    // The exclusion of the edge decades is needed: at the band edges the error is large.
    // This guards the test above against a response() that ignores the band altogether.
    let o = Oustaloup::new(0.5, H, [1e-3, 1e3], 5);
    let (re, im) = o.response(1e-4, H);
    let m = (re * re + im * im).sqrt();
    assert!(
        (m / 1e-4f64.powf(0.5) - 1.0).abs() > 0.5,
        "flat below band expected"
    );
}

#[test]
fn oustaloup_time_domain_matches_response() {
    // Drive the real filter with cos(w t) and fit the output over the last 10 s to
    // A cos + B sin + C + D t (the slow sections leave a drift); the fitted gain must match
    // response(w, h). Ties response() to the filter the controller really runs.
    for order in [0.5, -0.5, 0.9] {
        let w = 10.0;
        let mut op = FractionalOperator::new(FoMethod::Oustaloup, order, H, 1, [1e-3, 1e3], 5);
        let total = 30_000;
        let start = 20_000;
        // Normal equations for 4 basis functions.
        let mut ata = [[0.0f64; 4]; 4];
        let mut atb = [0.0f64; 4];
        for n in 0..total {
            let t = n as f64 * H;
            let y = op.apply((w * t).cos());
            if n >= start {
                let tt = t - 25.0;
                let phi = [(w * t).cos(), (w * t).sin(), 1.0, tt];
                for i in 0..4 {
                    atb[i] += phi[i] * y;
                    for j in 0..4 {
                        ata[i][j] += phi[i] * phi[j];
                    }
                }
            }
        }
        let c = solve4(ata, atb);
        // y = Re(H e^{jwt}) = Hr cos - Hi sin.
        let (hr, hi) = (c[0], -c[1]);
        let o = Oustaloup::new(order, H, [1e-3, 1e3], 5);
        let (re, im) = o.response(w, H);
        let err = ((hr - re).powi(2) + (hi - im).powi(2)).sqrt() / (re * re + im * im).sqrt();
        eprintln!("Oustaloup order {order}: time-domain gain ({hr:.6}, {hi:.6}) vs response ({re:.6}, {im:.6}), rel {err:.2e}");
        assert!(err < 1e-3, "order {order}: {err:e}");
    }
}

/// Gaussian elimination with partial pivoting (indices read clearer than iterators here).
#[allow(clippy::needless_range_loop)]
fn solve4(mut a: [[f64; 4]; 4], mut b: [f64; 4]) -> [f64; 4] {
    for k in 0..4 {
        let p = (k..4)
            .max_by(|&i, &j| a[i][k].abs().total_cmp(&a[j][k].abs()))
            .unwrap_or(k);
        a.swap(k, p);
        b.swap(k, p);
        for i in k + 1..4 {
            let f = a[i][k] / a[k][k];
            for j in k..4 {
                a[i][j] -= f * a[k][j];
            }
            b[i] -= f * b[k];
        }
    }
    let mut x = [0.0; 4];
    for k in (0..4).rev() {
        let s: f64 = (k + 1..4).map(|j| a[k][j] * x[j]).sum();
        x[k] = (b[k] - s) / a[k][k];
    }
    x
}

/// A deterministic, non-smooth test input.
fn input(n: usize) -> f64 {
    let t = n as f64 * H;
    (3.0 * t).sin() + 0.3 * (17.0 * t).cos() + if n.is_multiple_of(7) { 0.5 } else { -0.1 }
}

fn operators() -> Vec<(String, FractionalOperator)> {
    let mut v = Vec::new();
    for &a in &ALPHAS {
        for order in [a, -a] {
            v.push((
                format!("gl {order}"),
                FractionalOperator::new(FoMethod::Gl, order, H, 50, [1e-3, 1e3], 5),
            ));
            v.push((
                format!("oustaloup {order}"),
                FractionalOperator::new(FoMethod::Oustaloup, order, H, 1, [1e-3, 1e3], 5),
            ));
        }
    }
    v
}

#[test]
fn affine_eval_equals_apply() {
    // GL's apply is `scale x + history` and its affine form is `(scale, history)`: bitwise
    // equal. Oustaloup's apply runs the cascade section by section while the affine form folds
    // the sections into one (d, e), so the two agree to rounding only: bound the difference by
    // 1e-14 of the size of the terms (|d x| + |e|), about 45 ulps; a wrong e or d is off by far
    // more.
    let mut worst: f64 = 0.0;
    for (name, mut op) in operators() {
        for n in 0..300 {
            let x = input(n);
            let aff = op.affine();
            let mut probe = op.clone();
            let y = op.apply(x);
            let z = aff.eval(x);
            if name.starts_with("gl") {
                assert_eq!(z.to_bits(), y.to_bits(), "{name} step {n}");
            } else {
                let scale = (aff.d * x).abs() + aff.e.abs();
                let rel = (z - y).abs() / scale.max(f64::MIN_POSITIVE);
                worst = worst.max(rel);
                assert!(rel <= 1e-14, "{name} step {n}: affine {z} vs apply {y}");
            }
            // affine() must not change the operator: a clone taken after it sees the same.
            assert_eq!(probe.apply(x).to_bits(), y.to_bits(), "{name} step {n}");
        }
    }
    eprintln!("Oustaloup: worst |affine().eval(x) - apply(x)| / (|d x| + |e|) = {worst:.2e}");
}

#[test]
fn affine_form_is_exact() {
    // The operators are linear and time-invariant with zero pre-history, so the output must
    // be the convolution of the input with the impulse response g (g_0 = d). Check
    // out_n = d x_n + e_n with e_n = sum_{k<n} g_{n-k} x_k computed independently, and check
    // the impulse response against the formulas of docs/equations.md, fractional operators.
    let steps = 200;
    for (name, op0) in operators() {
        let mut imp = op0.clone();
        let g: Vec<f64> = (0..steps)
            .map(|n| imp.apply(if n == 0 { 1.0 } else { 0.0 }))
            .collect();
        let mut op = op0.clone();
        let xs: Vec<f64> = (0..steps).map(input).collect();
        for n in 0..steps {
            let aff = op.affine();
            assert_eq!(aff.d, g[0], "{name}: d must be constant (LTI)");
            let e: f64 = (0..n).map(|k| g[n - k] * xs[k]).sum();
            let scale = 1.0 + e.abs();
            assert!(
                (aff.e - e).abs() < 1e-9 * scale,
                "{name} step {n}: e {} vs convolution {e}",
                aff.e
            );
            // Exactness in x: the output for any newest sample is d x + e.
            for x in [xs[n], -2.5, 0.0, 1e3] {
                let mut p = op.clone();
                let y = p.apply(x);
                let want = aff.d * x + aff.e;
                assert!(
                    (y - want).abs() <= 1e-12 * (1.0 + want.abs()),
                    "{name}: {y} vs {want}"
                );
            }
            op.commit(xs[n]);
        }
        // Independent impulse responses.
        if name.starts_with("gl") {
            let order: f64 = name[3..].parse().unwrap();
            let mut w = 1.0;
            for (j, gj) in g.iter().enumerate() {
                if j > 0 {
                    w *= 1.0 - (order + 1.0) / j as f64;
                }
                let want = if j < 50 { w * H.powf(-order) } else { 0.0 };
                assert!(
                    (gj - want).abs() <= 1e-12 * want.abs().max(1e-300),
                    "{name} w_{j}: {gj} vs {want}"
                );
            }
        } else {
            // d = wh^r prod_k (c + wz_k)/(c + wp_k), c = 2/h (Tustin).
            let order: f64 = name[10..].parse().unwrap();
            let (wb, wh, nn) = (1e-3f64, 1e3f64, 5i32);
            let c = 2.0 / H;
            let mut d = wh.powf(order);
            for k in -nn..=nn {
                let base = (k + nn) as f64;
                let s = (2 * nn + 1) as f64;
                let wz = wb * (wh / wb).powf((base + (1.0 - order) / 2.0) / s);
                let wp = wb * (wh / wb).powf((base + (1.0 + order) / 2.0) / s);
                d *= (c + wz) / (c + wp);
            }
            assert!((g[0] - d).abs() < 1e-12 * d, "{name}: d {} vs {d}", g[0]);
        }
    }
}
