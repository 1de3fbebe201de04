//! Noise designs for K draws whose mean is a point prediction (the GAN's samples, the simulated
//! process's rollouts).
//!
//! Every row a design returns is an honest draw of the noise's distribution; the designs differ
//! only in how rows depend on each other, which decides how fast the mean of K samples settles:
//! - `Antithetic`: row 2i+1 is row 2i negated, which cancels the noise's odd effects in the mean.
//! - `Lhs` (antithetic Latin hypercube): also pairs rows (z, −z), and in each coordinate the K
//!   values fall one into each of K equal-probability strata. That also cancels the additive
//!   (one coordinate at a time) part of the effect, even effects, which antithetic pairs cannot:
//!   a trajectory's position is mostly a sum of per-step noise, so most of its variance goes.

use std::ops::Neg;

use rand::Rng;
use rand::seq::SliceRandom;

/// How the rows of one window's noise depend on each other.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Deserialize,
    serde::Serialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Design {
    /// Pairs (z, −z); pairs independent.
    Antithetic,
    /// Pairs (z, −z), stratified per coordinate (Latin hypercube).
    #[default]
    Lhs,
}

/// `k` rows of `d` symmetric noise values, row-major. `magnitude` maps u ~ U(0, 1) to |x| of one
/// coordinate (for N(0, 1): √2·erf⁻¹(u); for U(−a, a): a·u), so each value is ±magnitude(u) with
/// a fair sign. An odd `k` ends with one unpaired row.
pub fn symmetric_rows<R: Rng, T: Copy + Default + Neg<Output = T>>(
    rng: &mut R,
    design: Design,
    k: usize,
    d: usize,
    magnitude: impl Fn(f64) -> T,
) -> Vec<T> {
    let mut out = vec![T::default(); k * d];
    fill_symmetric_rows(rng, design, &mut out, d, magnitude);
    out
}

/// [`symmetric_rows`] into `out` (`out.len() / d` rows), so a caller batching many windows
/// writes each window's noise in place.
pub fn fill_symmetric_rows<R: Rng, T: Copy + Neg<Output = T>>(
    rng: &mut R,
    design: Design,
    out: &mut [T],
    d: usize,
    magnitude: impl Fn(f64) -> T,
) {
    let k = out.len().checked_div(d).unwrap_or(0);
    let pairs = k / 2;
    let mut strata: Vec<usize> = (0..pairs).collect();
    let signed = |rng: &mut R, m: T| if rng.random::<bool>() { m } else { -m };
    for i in 0..d {
        if design == Design::Lhs {
            strata.shuffle(rng);
        }
        for (p, &stratum) in strata.iter().enumerate() {
            let u: f64 = rng.random();
            // Pair p's |x| quantile: anywhere for antithetic, inside its own stratum for LHS.
            let q = match design {
                Design::Antithetic => u,
                Design::Lhs => (stratum as f64 + u) / pairs as f64,
            };
            let x = signed(rng, magnitude(q));
            out[2 * p * d + i] = x;
            out[(2 * p + 1) * d + i] = -x;
        }
        if k % 2 == 1 {
            let m = magnitude(rng.random());
            out[(k - 1) * d + i] = signed(rng, m);
        }
    }
}

/// |x| of a N(0, 1) value at quantile `u` of the half-normal: P(|Z| < x) = erf(x/√2).
pub fn half_normal(u: f64) -> f64 {
    // erf_inv(1) is infinite; u < 1 always, but keep the far tail finite for f32 callers.
    std::f64::consts::SQRT_2 * statrs::function::erf::erf_inv(u.min(1.0 - 1e-12))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rows(design: Design, k: usize, d: usize, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        symmetric_rows(&mut rng, design, k, d, half_normal)
    }

    #[test]
    fn rows_come_in_antithetic_pairs() {
        for design in [Design::Antithetic, Design::Lhs] {
            let z = rows(design, 5, 3, 1);
            assert_eq!(z.len(), 15);
            for p in 0..2 {
                for i in 0..3 {
                    assert_eq!(z[(2 * p + 1) * 3 + i], -z[2 * p * 3 + i], "{design:?}");
                }
            }
            assert_ne!(z[0..3], z[6..9]);
        }
    }

    #[test]
    fn lhs_puts_one_value_in_each_stratum() {
        // K = 20 values of a coordinate: one in each of the 20 equal-probability bins of N(0, 1).
        let k = 20;
        let z = rows(Design::Lhs, k, 6, 2);
        for i in 0..6 {
            let mut bins: Vec<usize> = (0..k)
                .map(|s| {
                    let p = 0.5 * (1.0 + statrs::function::erf::erf(z[s * 6 + i] / 2f64.sqrt()));
                    (p * k as f64) as usize
                })
                .collect();
            bins.sort_unstable();
            assert_eq!(bins, (0..k).collect::<Vec<_>>(), "coordinate {i}");
        }
        // Plain antithetic pairs do not (with overwhelming probability for this seed).
        let a = rows(Design::Antithetic, k, 1, 2);
        let mut bins: Vec<usize> = a
            .iter()
            .map(|x| {
                ((0.5 * (1.0 + statrs::function::erf::erf(x / 2f64.sqrt()))) * k as f64) as usize
            })
            .collect();
        bins.sort_unstable();
        bins.dedup();
        assert!(bins.len() < k);
    }

    #[test]
    fn every_row_is_a_standard_normal_draw() {
        // Pool row 0 (and row 1) over many windows: moments of N(0, 1) and independent coordinates.
        for design in [Design::Antithetic, Design::Lhs] {
            let n = 20_000;
            let mut sum = [0.0; 2];
            let mut sq = [0.0; 2];
            let mut cross = 0.0;
            let mut tail = 0usize;
            for w in 0..n {
                let z = rows(design, 20, 2, 100 + w as u64);
                for (j, x) in z[0..2].iter().enumerate() {
                    sum[j] += x;
                    sq[j] += x * x;
                }
                cross += z[0] * z[1];
                tail += usize::from(z[2].abs() > 1.96);
            }
            let n = n as f64;
            for j in 0..2 {
                assert!((sum[j] / n).abs() < 0.03, "{design:?} mean {}", sum[j] / n);
                assert!(
                    (sq[j] / n - 1.0).abs() < 0.04,
                    "{design:?} var {}",
                    sq[j] / n
                );
            }
            assert!((cross / n).abs() < 0.03, "{design:?} cov {}", cross / n);
            let share = tail as f64 / n;
            assert!(
                (share - 0.05).abs() < 0.006,
                "{design:?} P(|z| > 1.96) = {share}"
            );
        }
    }

    #[test]
    fn lhs_mean_of_an_additive_function_is_nearly_exact() {
        // f(z) = Σ z_i²: its mean over K plain pairs scatters; over an LHS design far less (its
        // tail stratum keeps some: about 0.37 of the spread here).
        let spread = |design: Design| {
            let means: Vec<f64> = (0..500)
                .map(|w| {
                    let z = rows(design, 20, 8, w);
                    z.chunks(8)
                        .map(|r| r.iter().map(|x| x * x).sum::<f64>())
                        .sum::<f64>()
                        / 20.0
                })
                .collect();
            let m = means.iter().sum::<f64>() / means.len() as f64;
            (means.iter().map(|x| (x - m).powi(2)).sum::<f64>() / means.len() as f64).sqrt()
        };
        let (plain, lhs) = (spread(Design::Antithetic), spread(Design::Lhs));
        assert!(lhs < 0.5 * plain, "lhs {lhs} vs antithetic {plain}");
    }
}
