//! How surprising a real future is under a prediction, as a p-value against normal flights.
//!
//! Two scores, both computed once the ten points that followed a window have arrived:
//! - **energy**: the truth's mean distance to the K samples over the samples' mean distance to
//!   each other (whole 10-point trajectories). Scale-free, so one table serves slow and fast
//!   phases of a flight; high is surprising. Unlike the truth's rank among the samples it is
//!   not limited to K+1 levels, so a 1% threshold exists at K = 20.
//! - **discriminator**: the GAN discriminator's logit for the observed window followed by the
//!   truth; low is surprising.
//!
//! Each is turned into a p-value by its [`Reference`]: the empirical distribution of the score
//! on normal training flights, so the p-value is uniform on such flights by construction.

use serde::{Deserialize, Serialize};

use crate::core::msg::{HORIZON, Point};

/// Distance between two whole predictions: the root of the summed squared point distances.
fn traj_dist(a: &[Point; HORIZON], b: &[Point; HORIZON]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f64>())
        .sum::<f64>()
        .sqrt()
}

/// The energy score's two terms as a ratio: E‖X − y‖ / E‖X − X′‖ over the samples. About 1 for
/// a truth drawn like the samples; large when it lies outside them. `None` with fewer than two
/// samples or no spread.
pub fn energy_ratio(samples: &[[Point; HORIZON]], truth: &[Point; HORIZON]) -> Option<f64> {
    let k = samples.len();
    if k < 2 {
        return None;
    }
    let to_truth = samples.iter().map(|s| traj_dist(s, truth)).sum::<f64>() / k as f64;
    let mut pair = 0.0;
    for i in 0..k {
        for j in i + 1..k {
            pair += traj_dist(&samples[i], &samples[j]);
        }
    }
    let pair = pair / (k * (k - 1) / 2) as f64;
    (pair > 0.0 && to_truth.is_finite()).then(|| to_truth / pair)
}

/// Which tail of a score is surprising.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Tail {
    High,
    Low,
}

/// A score's distribution on normal flights: `quantiles[i]` is the `i / (len − 1)` quantile of
/// `n` scores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    pub tail: Tail,
    pub n: usize,
    pub quantiles: Vec<f64>,
}

/// Quantile levels kept in a reference (enough for a p-value to 0.1%).
pub const LEVELS: usize = 1001;

impl Reference {
    /// The reference of these scores (non-finite ones are left out).
    pub fn fit(scores: &[f64], tail: Tail) -> Option<Self> {
        let mut v: Vec<f64> = scores.iter().copied().filter(|s| s.is_finite()).collect();
        if v.len() < 2 {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let quantiles = (0..LEVELS)
            .map(|i| {
                let pos = i as f64 / (LEVELS - 1) as f64 * (n - 1) as f64;
                let lo = pos.floor() as usize;
                let hi = pos.ceil() as usize;
                v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
            })
            .collect();
        Some(Self { tail, n, quantiles })
    }

    /// The share of normal scores at least as surprising as `score`, between 0 and 1.
    pub fn p_value(&self, score: f64) -> f64 {
        let q = &self.quantiles;
        if score.is_nan() || q.len() < 2 {
            return 1.0;
        }
        // CDF by linear interpolation between levels.
        let m = (q.len() - 1) as f64;
        let cdf = if score <= q[0] {
            0.0
        } else if score >= q[q.len() - 1] {
            1.0
        } else {
            let i = q.partition_point(|v| *v <= score).clamp(1, q.len() - 1);
            let (a, b) = (q[i - 1], q[i]);
            let frac = if b > a { (score - a) / (b - a) } else { 1.0 };
            ((i - 1) as f64 + frac) / m
        };
        // Beyond every normal score: the smallest p-value the reference can vouch for.
        let floor = 1.0 / (self.n + 1) as f64;
        let p = match self.tail {
            Tail::High => 1.0 - cdf,
            Tail::Low => cdf,
        };
        p.max(floor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn gaussian(rng: &mut impl rand::Rng, shift: f64) -> [Point; HORIZON] {
        std::array::from_fn(|_| {
            std::array::from_fn(|_| {
                let n: f64 = StandardNormal.sample(&mut *rng);
                shift + n
            })
        })
    }

    /// A truth drawn as the samples are gets a p-value uniform on fresh windows (the share
    /// under 1%, 10% and 50% near those), and one shifted by two spreads is nearly always
    /// flagged at 1%.
    #[test]
    fn p_values_are_uniform_for_calibrated_samples_and_small_for_outliers() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let ratio = |rng: &mut rand_chacha::ChaCha8Rng, shift: f64| {
            let samples: Vec<_> = (0..20).map(|_| gaussian(rng, 0.0)).collect();
            energy_ratio(&samples, &gaussian(rng, shift)).expect("spread")
        };
        let normal: Vec<f64> = (0..5000).map(|_| ratio(&mut rng, 0.0)).collect();
        let reference = Reference::fit(&normal, Tail::High).expect("fits");
        let fresh: Vec<f64> = (0..5000)
            .map(|_| reference.p_value(ratio(&mut rng, 0.0)))
            .collect();
        for alpha in [0.01, 0.1, 0.5] {
            let share = fresh.iter().filter(|p| **p < alpha).count() as f64 / 5000.0;
            // Binomial standard error at 5000, times 4, plus the reference's own noise.
            let tol = 4.0 * (alpha * (1.0 - alpha) / 5000.0_f64).sqrt() + 0.01;
            assert!((share - alpha).abs() < tol, "alpha {alpha}: {share}");
        }
        let flagged = (0..500)
            .filter(|_| reference.p_value(ratio(&mut rng, 2.0)) < 0.01)
            .count();
        assert!(flagged > 450, "{flagged} of 500");
    }

    #[test]
    fn the_low_tail_flags_small_scores_and_p_never_reaches_zero() {
        let scores: Vec<f64> = (0..100).map(f64::from).collect();
        let r = Reference::fit(&scores, Tail::Low).expect("fits");
        assert!((r.p_value(49.5) - 0.5).abs() < 1e-9);
        assert_eq!(r.p_value(-1e9), 1.0 / 101.0);
        assert_eq!(r.p_value(1e9), 1.0);
        assert_eq!(r.p_value(f64::NAN), 1.0);
        let h = Reference::fit(&scores, Tail::High).expect("fits");
        assert!((h.p_value(89.1) - 0.1).abs() < 1e-9);
        assert!(energy_ratio(&[[[0.0; 3]; HORIZON]; 2], &[[1.0; 3]; HORIZON]).is_none());
    }
}
