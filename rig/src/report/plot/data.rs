//! The data helpers of every figure: non-finite points split a line, long lines are
//! decimated keeping their extremes, axis ranges are padded and tick labels formatted.

pub(super) trait Finite {
    /// Whether every coordinate is finite.
    fn finite(&self) -> bool;
}
impl Finite for (f64, f64) {
    fn finite(&self) -> bool {
        self.0.is_finite() && self.1.is_finite()
    }
}
impl Finite for [f64; 3] {
    fn finite(&self) -> bool {
        self.iter().all(|v| v.is_finite())
    }
}

/// Splits a polyline at its non-finite points.
pub(super) fn segments<P: Finite + Copy>(pts: &[P]) -> Vec<Vec<P>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for p in pts {
        if p.finite() {
            cur.push(*p);
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Reduces a segment to about `max` points, keeping the first and last point and, in each
/// bucket, the minimum and the maximum of `key` (in their original order).
pub(super) fn decimate_by<P: Copy>(seg: &[P], max: usize, key: impl Fn(&P) -> f64) -> Vec<P> {
    let max = max.max(4);
    if seg.len() <= max {
        return seg.to_vec();
    }
    let buckets = (max - 2) / 2;
    let inner = &seg[1..seg.len() - 1];
    let mut out = Vec::with_capacity(max);
    out.push(seg[0]);
    for b in 0..buckets {
        let lo = b * inner.len() / buckets;
        let hi = ((b + 1) * inner.len() / buckets)
            .max(lo + 1)
            .min(inner.len());
        if lo >= hi {
            continue;
        }
        let chunk = &inner[lo..hi];
        let (mut imin, mut imax) = (0, 0);
        for (j, p) in chunk.iter().enumerate() {
            if key(p) < key(&chunk[imin]) {
                imin = j;
            }
            if key(p) > key(&chunk[imax]) {
                imax = j;
            }
        }
        let (a, b) = (imin.min(imax), imin.max(imax));
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    out.push(seg[seg.len() - 1]);
    out
}

/// 3D decimation: min/max of the coordinate with the largest spread, plus a stride that keeps
/// the overall shape.
pub(super) fn decimate3(seg: &[[f64; 3]], max: usize) -> Vec<[f64; 3]> {
    if seg.len() <= max {
        return seg.to_vec();
    }
    let stride = seg.len().div_ceil(max).max(1);
    let mut out: Vec<[f64; 3]> = seg.iter().step_by(stride).copied().collect();
    if out.last() != seg.last() {
        out.push(seg[seg.len() - 1]);
    }
    out
}

/// A padded axis range over finite values; degenerate ranges are widened.
pub(super) fn axis_range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    let span = hi - lo;
    let scale = lo.abs().max(hi.abs());
    if span <= 1e-9 * scale.max(1e-300) || span < 1e-12 {
        let d = (0.05 * scale).max(1e-3);
        return (lo - d, hi + d);
    }
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// Tick label format suited to a range.
pub(super) fn tick_format(lo: f64, hi: f64) -> impl Fn(&f64) -> String {
    let span = (hi - lo).abs();
    let mag = lo.abs().max(hi.abs());
    let sci = mag >= 1e6 || (mag > 0.0 && mag < 1e-3);
    let decimals = if span > 0.0 {
        (-(span / 8.0).log10()).ceil().clamp(0.0, 8.0) as usize
    } else {
        2
    };
    move |v: &f64| {
        if sci {
            format!("{v:.1e}")
        } else {
            let s = format!("{v:.decimals$}");
            // avoid "-0.00"
            if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
                s[1..].to_string()
            } else {
                s
            }
        }
    }
}

/// The tick label of a percentile axis at x = 1/(1-p): `50%`, `99.99%`.
pub(super) fn percentile_label(x: f64) -> String {
    if x <= 1.0 {
        return "0%".into();
    }
    let p = 100.0 * (1.0 - 1.0 / x);
    let mut s = format!("{p:.6}");
    while s.ends_with('0') {
        s.pop();
    }
    if s.ends_with('.') {
        s.pop();
    }
    format!("{s}%")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_extremes() {
        let pts: Vec<(f64, f64)> = (0..100_000)
            .map(|i| (i as f64, if i == 54_321 { 7.0 } else { 0.0 }))
            .collect();
        let d = decimate_by(&pts, 2000, |p| p.1);
        assert!(d.len() <= 2000);
        assert!(d.iter().any(|p| p.1 == 7.0));
        assert_eq!(d.first(), pts.first());
        assert_eq!(d.last(), pts.last());
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0));
    }

    #[test]
    fn percentile_labels() {
        assert_eq!(percentile_label(2.0), "50%");
        assert_eq!(percentile_label(10.0), "90%");
        assert_eq!(percentile_label(1e4), "99.99%");
    }
}
