//! Second-order command filter for the attitude references (docs/equations.md, command
//! filter).

/// A critically damped second-order filter `x'' = w^2 (r - x) - 2 w x'`, discretised
/// exactly for a reference held over each step. Yields the reference and its first two
/// derivatives, which eq. 37 and 43 need and the paper never gives.
#[derive(Debug, Clone, Copy)]
pub struct CommandFilter {
    w: f64,
    h: f64,
    phi: [[f64; 2]; 2],
    x: f64,
    v: f64,
    /// The raw reference of the newest step, held over a gap ([`CommandFilter::step_after`]).
    r: f64,
}

/// The exact transition matrix of the filter's homogeneous part over `t` seconds,
/// `Phi(t) = e^(-w t) [[1 + w t, t], [-w^2 t, 1 - w t]]` (the state is `(x - r, x')` for a
/// held `r`). `Phi(h)^g = Phi(g h)`.
fn transition(w: f64, t: f64) -> [[f64; 2]; 2] {
    let e = (-w * t).exp();
    [
        [e * (1.0 + w * t), e * t],
        [-e * w * w * t, e * (1.0 - w * t)],
    ]
}

/// Output of the filter at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Filtered {
    /// Reference.
    pub x: f64,
    /// First derivative.
    pub xd: f64,
    /// Second derivative.
    pub xdd: f64,
}

impl CommandFilter {
    /// Filter of natural frequency `w` (rad/s) at step `h`, starting at rest at `x0`.
    pub fn new(w: f64, h: f64, x0: f64) -> Self {
        CommandFilter {
            w,
            h,
            phi: transition(w, h),
            x: x0,
            v: 0.0,
            r: x0,
        }
    }

    /// Restarts at rest at `x0`.
    pub fn reset(&mut self, x0: f64) {
        self.x = x0;
        self.v = 0.0;
        self.r = x0;
    }

    /// Returns the output for raw reference `r`, then advances one step with `r` held.
    #[inline]
    pub fn step(&mut self, r: f64) -> Filtered {
        self.step_after(r, 1)
    }

    /// [`CommandFilter::step`] for a raw reference that arrives `steps >= 1` periods after
    /// the previous one: the filter first advances `steps - 1` periods with the previous raw
    /// reference held (zero-order hold, exactly: `Phi((steps - 1) h)`, docs/equations.md,
    /// time-true memory), then steps as usual. `steps = 1` is [`CommandFilter::step`].
    #[inline]
    pub fn step_after(&mut self, r: f64, steps: u64) -> Filtered {
        if steps > 1 {
            let [[a, b], [c, d]] = transition(self.w, (steps - 1) as f64 * self.h);
            let dx = self.x - self.r;
            self.x = self.r + a * dx + b * self.v;
            self.v = c * dx + d * self.v;
        }
        self.r = r;
        let w = self.w;
        let out = Filtered {
            x: self.x,
            xd: self.v,
            xdd: w * w * (r - self.x) - 2.0 * w * self.v,
        };
        let dx = self.x - r;
        let [[a, b], [c, d]] = self.phi;
        self.x = r + a * dx + b * self.v;
        self.v = c * dx + d * self.v;
        out
    }
}
