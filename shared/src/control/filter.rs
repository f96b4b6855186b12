//! Second-order command filter for the attitude references (docs/equations.md, command
//! filter).

/// A critically damped second-order filter `x'' = w^2 (r - x) - 2 w x'`, discretised
/// exactly for a reference held over each step. Yields the reference and its first two
/// derivatives, which eq. 37 and 43 need and the paper never gives.
#[derive(Debug, Clone, Copy)]
pub struct CommandFilter {
    w: f64,
    phi: [[f64; 2]; 2],
    x: f64,
    v: f64,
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
        let e = (-w * h).exp();
        let phi = [
            [e * (1.0 + w * h), e * h],
            [-e * w * w * h, e * (1.0 - w * h)],
        ];
        CommandFilter {
            w,
            phi,
            x: x0,
            v: 0.0,
        }
    }

    /// Restarts at rest at `x0`.
    pub fn reset(&mut self, x0: f64) {
        self.x = x0;
        self.v = 0.0;
    }

    /// Returns the output for raw reference `r`, then advances one step with `r` held.
    #[inline]
    pub fn step(&mut self, r: f64) -> Filtered {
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
