//! Mean and sample standard deviation, as the paper's tables report them.

/// Mean ± sample std (n - 1 in the denominator) of a set of values.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MeanStd {
    pub mean: f64,
    pub std: f64,
    pub n: usize,
}

impl MeanStd {
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        if n == 0 {
            return Self {
                mean: f64::NAN,
                std: f64::NAN,
                n,
            };
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            f64::NAN
        };
        Self { mean, std, n }
    }
}

impl std::fmt::Display for MeanStd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = f.precision().unwrap_or(2);
        write!(f, "{:.p$}±{:.p$}", self.mean, self.std)
    }
}

/// Euclidean distance of two points.
pub fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Clustered standard error of a ratio estimate `Σ numerator / Σ denominator` whose cases come
/// in groups `(denominator, numerator)` (a flight's windows, a scenario's conflicts): the
/// groups are the independent units. NaN with fewer than two groups or nothing counted.
pub fn ratio_se(groups: &[(f64, f64)]) -> f64 {
    let n: f64 = groups.iter().map(|g| g.0).sum();
    let hits: f64 = groups.iter().map(|g| g.1).sum();
    let g = groups.len();
    if g < 2 || n == 0.0 {
        return f64::NAN;
    }
    let p = hits / n;
    let ss: f64 = groups.iter().map(|(m, h)| (h - p * m).powi(2)).sum();
    (ss / n.powi(2) * g as f64 / (g - 1) as f64).sqrt()
}

/// The `q`-quantile of `v` (the ⌈q·n⌉-th smallest; sorts `v`), or None when empty.
pub fn quantile(v: &mut [f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let i = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    Some(v[i])
}

/// Mean and its standard error (NaN below two values).
pub fn mean_se(v: &[f64]) -> (f64, f64) {
    let m = MeanStd::of(v);
    (m.mean, m.std / (m.n as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_std() {
        let m = MeanStd::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m.mean, 2.5);
        assert!((m.std - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(format!("{m}"), "2.50±1.29");
        assert!(MeanStd::of(&[]).mean.is_nan());
    }
}
