//! Discrete fractional-order operators (docs/equations.md, fractional operators).
//!
//! All operators use the Riemann-Liouville convention with zero pre-history: the signal
//! is taken as zero before the first committed sample. Each one is affine in its newest
//! input, `out_n = D x_n + E` ([`Affine`]), which lets FOBSMC solve its algebraic loop
//! exactly (docs/equations.md, the algebraic loop): call [`FractionalOperator::affine`],
//! solve for `x_n`, then [`FractionalOperator::commit`] it.

use serde::{Deserialize, Serialize};

/// The affine form `out_n = d * x_n + e` of an operator at the current step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine {
    /// Weight of the newest input sample.
    pub d: f64,
    /// Contribution of the history (all committed samples).
    pub e: f64,
}

impl Affine {
    /// Output for a given newest sample.
    #[inline]
    pub fn eval(self, x: f64) -> f64 {
        self.d * x + self.e
    }
}

/// Which discretisation of `D^r` a controller uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FoMethod {
    /// Grunwald-Letnikov with a short-memory window of `window` samples.
    Gl,
    /// Grunwald-Letnikov with full memory (the reference; window = whole flight).
    GlFull,
    /// Oustaloup's recursive approximation, discretised with Tustin.
    Oustaloup,
}

impl FoMethod {
    /// The name used on the command line and in results.
    pub fn as_str(self) -> &'static str {
        match self {
            FoMethod::Gl => "gl",
            FoMethod::GlFull => "gl-full",
            FoMethod::Oustaloup => "oustaloup",
        }
    }
}

/// Grunwald-Letnikov operator of order `r` (r > 0 derivative, r < 0 integral).
///
/// `D^r f(t_n) ~ h^-r sum_{j=0..L-1} w_j f_{n-j}`, `w_0 = 1`, `w_j = w_{j-1}(1 - (r+1)/j)`.
/// The last `L - 1` samples live in a mirrored ring buffer so that the history sum is a
/// contiguous dot product; weights are precomputed once.
#[derive(Debug, Clone)]
pub struct GrunwaldLetnikov {
    order: f64,
    scale: f64,
    /// `w_1 .. w_{L-1}`, already multiplied by `h^-r`.
    weights: Vec<f64>,
    /// Mirrored history, `2 (L-1)` long; `hist[pos..pos + L-1]` runs newest to oldest.
    hist: Vec<f64>,
    pos: usize,
}

impl GrunwaldLetnikov {
    /// Builds the operator for order `r`, step `h` (s) and a window of `window >= 1` samples.
    pub fn new(order: f64, h: f64, window: usize) -> Self {
        let window = window.max(1);
        let scale = h.powf(-order);
        let m = window - 1;
        let mut weights = Vec::with_capacity(m);
        let mut w = 1.0;
        for j in 1..=m {
            w *= 1.0 - (order + 1.0) / j as f64;
            weights.push(w * scale);
        }
        GrunwaldLetnikov {
            order,
            scale,
            weights,
            hist: vec![0.0; 2 * m],
            pos: 0,
        }
    }

    /// The order `r`.
    pub fn order(&self) -> f64 {
        self.order
    }

    /// The window length `L` in samples (including the newest one).
    pub fn window(&self) -> usize {
        self.weights.len() + 1
    }

    fn history_sum(&self) -> f64 {
        let m = self.weights.len();
        let h = &self.hist[self.pos..self.pos + m];
        // Four independent accumulators: float sums are not reassociated by the compiler.
        let mut acc = [0.0f64; 4];
        let (wc, wr) = self.weights.split_at(m - m % 4);
        let (hc, hr) = h.split_at(m - m % 4);
        for (w, x) in wc.chunks_exact(4).zip(hc.chunks_exact(4)) {
            acc[0] += w[0] * x[0];
            acc[1] += w[1] * x[1];
            acc[2] += w[2] * x[2];
            acc[3] += w[3] * x[3];
        }
        let mut tail = 0.0;
        for (w, x) in wr.iter().zip(hr) {
            tail += w * x;
        }
        (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
    }

    fn push(&mut self, x: f64) {
        let m = self.weights.len();
        if m == 0 {
            return;
        }
        self.pos = if self.pos == 0 { m - 1 } else { self.pos - 1 };
        self.hist[self.pos] = x;
        self.hist[self.pos + m] = x;
    }

    /// Zero-order hold over `n` missing samples: the newest committed sample is pushed
    /// again `n` times (0 before any commit, the zero pre-history). Capped at `L - 1`
    /// pushes, after which the window holds nothing else (docs/equations.md, time-true
    /// memory).
    fn hold(&mut self, n: u64) {
        let m = self.weights.len();
        if m == 0 {
            return;
        }
        let last = self.hist[self.pos];
        for _ in 0..n.min(m as u64) {
            self.push(last);
        }
    }

    /// Back to the freshly built state: an empty (all-zero) history.
    fn reset(&mut self) {
        self.hist.fill(0.0);
        self.pos = 0;
    }
}

/// Oustaloup's approximation of `s^r` on `[wb, wh]` with `2N+1` sections, each
/// discretised with Tustin (FOMCON `oustapp` poles and zeros; docs/equations.md,
/// Oustaloup).
#[derive(Debug, Clone)]
pub struct Oustaloup {
    order: f64,
    band: [f64; 2],
    n: usize,
    gain: f64,
    /// Per section: `(b0, b1, a1)` of `y_n = b0 x_n + b1 x_{n-1} - a1 y_{n-1}`.
    coef: Vec<[f64; 3]>,
    /// Per section: `(x_{n-1}, y_{n-1})`.
    state: Vec<[f64; 2]>,
    /// The affine form of the next step, `D = gain prod b0` and `E` from the state; updated
    /// in the same pass as the state, so [`FractionalOperator::affine`] costs nothing.
    next: Affine,
}

impl Oustaloup {
    /// Builds the filter for order `r`, step `h`, band `[wb, wh]` rad/s and `N`.
    pub fn new(order: f64, h: f64, band: [f64; 2], n: usize) -> Self {
        let [wb, wh] = band;
        let sections = 2 * n + 1;
        let c = 2.0 / h;
        let ratio = wh / wb;
        let coef: Vec<[f64; 3]> = (0..sections)
            .map(|i| {
                let k = i as f64; // k + N in the formula
                let wz = wb * ratio.powf((k + (1.0 - order) / 2.0) / sections as f64);
                let wp = wb * ratio.powf((k + (1.0 + order) / 2.0) / sections as f64);
                let den = c + wp;
                [(c + wz) / den, (wz - c) / den, (wp - c) / den]
            })
            .collect();
        Oustaloup {
            order,
            band,
            n,
            gain: wh.powf(order),
            state: vec![[0.0; 2]; coef.len()],
            next: Affine {
                d: coef.iter().fold(wh.powf(order), |d, c| d * c[0]),
                e: 0.0,
            },
            coef,
        }
    }

    /// The order `r`.
    pub fn order(&self) -> f64 {
        self.order
    }

    /// The band `[wb, wh]`, rad/s.
    pub fn band(&self) -> [f64; 2] {
        self.band
    }

    /// `N` (the filter has `2N+1` sections).
    pub fn n(&self) -> usize {
        self.n
    }

    /// Runs the cascade on the newest sample, updating the section states; returns the output.
    #[inline]
    fn advance(&mut self, x: f64) -> f64 {
        let mut u = self.gain * x;
        // Two independent chains in one pass: the new states, and the next step's E
        // (`e = b0 e + b1 x_{n-1} - a1 y_{n-1}` over the new states).
        let mut e = 0.0;
        for (&[b0, b1, a1], st) in self.coef.iter().zip(self.state.iter_mut()) {
            let y = b0 * u + b1 * st[0] - a1 * st[1];
            *st = [u, y];
            e = b0 * e + b1 * u - a1 * y;
            u = y;
        }
        self.next.e = e;
        u
    }

    /// Zero-order hold over `n` missing samples: the cascade runs `n` more steps on the
    /// newest committed input. Section 0's stored `x_{n-1}` is that input times the gain,
    /// exactly as [`Oustaloup::advance`] fed it, so this equals `n` commits of that sample
    /// bit for bit.
    fn hold(&mut self, n: u64) {
        let Some(first) = self.state.first() else {
            return;
        };
        let u0 = first[0];
        for _ in 0..n {
            let mut u = u0;
            let mut e = 0.0;
            for (&[b0, b1, a1], st) in self.coef.iter().zip(self.state.iter_mut()) {
                let y = b0 * u + b1 * st[0] - a1 * st[1];
                *st = [u, y];
                e = b0 * e + b1 * u - a1 * y;
                u = y;
            }
            self.next.e = e;
        }
    }

    /// Back to the freshly built state: every section at rest.
    fn reset(&mut self) {
        self.state.fill([0.0; 2]);
        self.next.e = 0.0;
    }

    /// The frequency response of the discrete filter at `w` rad/s for step `h`.
    pub fn response(&self, w: f64, h: f64) -> (f64, f64) {
        // z^-1 = e^{-j w h}; each section (b0 + b1 z^-1) / (1 + a1 z^-1).
        let (s, c) = (-(w * h)).sin_cos();
        let (mut re, mut im) = (self.gain, 0.0);
        for &[b0, b1, a1] in &self.coef {
            let (nr, ni) = (b0 + b1 * c, b1 * s);
            let (dr, di) = (1.0 + a1 * c, a1 * s);
            let den = dr * dr + di * di;
            let (qr, qi) = ((nr * dr + ni * di) / den, (ni * dr - nr * di) / den);
            (re, im) = (re * qr - im * qi, re * qi + im * qr);
        }
        (re, im)
    }
}

/// One discrete fractional operator, any method. Static dispatch keeps `step` inlinable.
#[derive(Debug, Clone)]
pub enum FractionalOperator {
    /// Grunwald-Letnikov (short or full memory).
    Gl(GrunwaldLetnikov),
    /// Oustaloup with Tustin.
    Oustaloup(Oustaloup),
}

impl FractionalOperator {
    /// Builds an operator of order `r` for step `h` from the method's settings.
    /// `window` is used by GL; `band` and `n` by Oustaloup.
    pub fn new(
        method: FoMethod,
        order: f64,
        h: f64,
        window: usize,
        band: [f64; 2],
        n: usize,
    ) -> Self {
        match method {
            FoMethod::Gl | FoMethod::GlFull => {
                FractionalOperator::Gl(GrunwaldLetnikov::new(order, h, window))
            }
            FoMethod::Oustaloup => FractionalOperator::Oustaloup(Oustaloup::new(order, h, band, n)),
        }
    }

    /// The affine form of the output at the current step, before the newest sample is known.
    #[inline]
    pub fn affine(&self) -> Affine {
        match self {
            FractionalOperator::Gl(g) => Affine {
                d: g.scale,
                e: g.history_sum(),
            },
            FractionalOperator::Oustaloup(o) => o.next,
        }
    }

    /// Commits the newest sample `x` into the history.
    #[inline]
    pub fn commit(&mut self, x: f64) {
        match self {
            FractionalOperator::Gl(g) => g.push(x),
            FractionalOperator::Oustaloup(o) => {
                o.advance(x);
            }
        }
    }

    /// Advances the operator over `n` missing samples with its input held (zero-order
    /// hold: the newest committed sample repeated, docs/equations.md, time-true memory),
    /// so that the next commit lands `n + 1` periods after the previous one. `hold(0)`
    /// does nothing.
    #[inline]
    pub fn hold(&mut self, n: u64) {
        if n == 0 {
            return;
        }
        match self {
            FractionalOperator::Gl(g) => g.hold(n),
            FractionalOperator::Oustaloup(o) => o.hold(n),
        }
    }

    /// Forgets the whole history: the operator is as freshly built (no allocation).
    pub fn reset(&mut self) {
        match self {
            FractionalOperator::Gl(g) => g.reset(),
            FractionalOperator::Oustaloup(o) => o.reset(),
        }
    }

    /// Output for the newest sample `x`, committing it. Equal to `affine().eval(x)`
    /// followed by `commit(x)`; the Oustaloup cascade does both in one pass.
    #[inline]
    pub fn apply(&mut self, x: f64) -> f64 {
        match self {
            FractionalOperator::Gl(g) => {
                let out = g.scale * x + g.history_sum();
                g.push(x);
                out
            }
            FractionalOperator::Oustaloup(o) => o.advance(x),
        }
    }
}
