//! The four channel laws of the paper, in the common form of docs/equations.md (channel
//! laws).
//!
//! Each channel (x, y, z, phi, theta, psi) gets `e1 = q - q_d`, `e1d = qd - qd_d` and the
//! reference acceleration `qdd_d`, and returns the commanded second derivative `a`.

use crate::fractional::FractionalOperator;
use serde::{Deserialize, Serialize};

/// Gains of one channel. Which ones a law reads is stated on [`LawKind`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelGains {
    /// Virtual-control gain k1 (eqs. 11, 29).
    pub k1: f64,
    /// Surface / backstepping gain c (BC, SMC, BSMC).
    pub c: f64,
    /// Switching gain eta (SMC, BSMC, FOBSMC).
    pub eta: f64,
    /// Fractional surface gain k2 (eq. 15; FOBSMC).
    pub k2: f64,
    /// Fractional reaching gain h (eq. 18; FOBSMC).
    pub h: f64,
}

/// The integer- and fractional-order laws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LawKind {
    /// Backstepping: `a = qdd_d - k1 e1d - e1 - c e2`.
    Bc,
    /// Sliding mode on `s = e2`: `a = qdd_d - k1 e1d - eta sgn(s) - c s`.
    Smc,
    /// Backstepping sliding mode: `a = qdd_d - k1 e1d - e1 - eta sgn(S) - c S`, `S = e2`.
    Bsmc,
    /// Fractional-order backstepping sliding mode (eqs. 15, 19, 37, 43, 44).
    Fobsmc,
}

/// One channel's law with its state (the two fractional operators for FOBSMC).
#[derive(Debug, Clone)]
pub struct ChannelLaw {
    kind: LawKind,
    g: ChannelGains,
    /// `D^-alpha` applied to `e2` (eq. 15).
    integral: Option<FractionalOperator>,
    /// `D^alpha` applied to `v = e2d/k2 + eta sgn(S) + h S` (three terms merged, Lemma 1).
    derivative: Option<FractionalOperator>,
}

/// Signum with `sgn(0) = 0`.
#[inline]
pub fn sgn(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

impl ChannelLaw {
    /// An integer-order law (`Bc`, `Smc`, `Bsmc`).
    pub fn integer(kind: LawKind, g: ChannelGains) -> Self {
        debug_assert!(kind != LawKind::Fobsmc);
        ChannelLaw {
            kind,
            g,
            integral: None,
            derivative: None,
        }
    }

    /// FOBSMC with its two operators, `D^-alpha` and `D^alpha`.
    pub fn fobsmc(
        g: ChannelGains,
        integral: FractionalOperator,
        derivative: FractionalOperator,
    ) -> Self {
        ChannelLaw {
            kind: LawKind::Fobsmc,
            g,
            integral: Some(integral),
            derivative: Some(derivative),
        }
    }

    /// The gains.
    pub fn gains(&self) -> &ChannelGains {
        &self.g
    }

    /// Advances the law's memory over `n` missing periods with each operator's input
    /// held (FOBSMC: `e2` into `D^-alpha`, `v` into `D^alpha`; docs/equations.md,
    /// time-true memory). The integer-order laws have no memory.
    #[inline]
    pub fn hold(&mut self, n: u64) {
        for op in self.integral.iter_mut().chain(self.derivative.iter_mut()) {
            op.hold(n);
        }
    }

    /// Forgets the operators' histories: the law is as freshly built.
    pub fn reset(&mut self) {
        for op in self.integral.iter_mut().chain(self.derivative.iter_mut()) {
            op.reset();
        }
    }

    /// Commanded second derivative of the coordinate.
    #[inline]
    pub fn step(&mut self, e1: f64, e1d: f64, qdd_d: f64) -> f64 {
        let g = &self.g;
        let e2 = e1d + g.k1 * e1;
        match self.kind {
            LawKind::Bc => qdd_d - g.k1 * e1d - e1 - g.c * e2,
            LawKind::Smc => qdd_d - g.k1 * e1d - g.eta * sgn(e2) - g.c * e2,
            LawKind::Bsmc => qdd_d - g.k1 * e1d - e1 - g.eta * sgn(e2) - g.c * e2,
            LawKind::Fobsmc => {
                let (Some(int), Some(der)) = (self.integral.as_mut(), self.derivative.as_mut())
                else {
                    unreachable!("FOBSMC is built with both operators")
                };
                // Eq. 15: S = k1 e1 + e1d + k2 D^-alpha e2.
                let s = g.k1 * e1 + e1d + g.k2 * int.apply(e2);
                // Algebraic loop solved exactly: q (1 + D/k2) = -(D c_n + E), q = e2d_n.
                let c_n = g.eta * sgn(s) + g.h * s;
                let aff = der.affine();
                let q = -(aff.d * c_n + aff.e) / (1.0 + aff.d / g.k2);
                der.commit(q / g.k2 + c_n);
                q + qdd_d - g.k1 * e1d
            }
        }
    }
}
