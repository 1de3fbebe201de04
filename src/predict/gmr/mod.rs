//! Gaussian Mixture Regression (Calinon 2007; as in the Python `gmr` package, Fabisch 2021).
//!
//! A Gaussian mixture over the joint vector `[x, y]` (x observed, y to predict). Conditioning
//! on x gives again a mixture: component k has weight ∝ π_k N(x; μ_x, Σ_xx), mean
//! μ_y + G_k (x − μ_x) with gain G_k = Σ_yx Σ_xx⁻¹, and covariance Σ_yy − G_k Σ_xy. Everything
//! that does not depend on x is computed once in [`Conditioner::new`] (the gain, the conditional
//! covariance and its Cholesky factor, the Cholesky factor and log-determinant of Σ_xx), so a
//! prediction costs triangular solves and products, no inversion. Weights are computed in log
//! space, so a window far from every component still gets finite weights.

pub mod fit;
pub mod model;

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum GmrError {
    #[error("component {k}: {what} is not positive definite")]
    NotPositiveDefinite { k: usize, what: &'static str },
    #[error("mixture shape: {0}")]
    Shape(String),
}

/// A Gaussian mixture over `dim` dimensions.
#[derive(Debug, Clone, PartialEq)]
pub struct Gmm {
    pub priors: Vec<f64>,
    pub means: Vec<DVector<f64>>,
    pub covariances: Vec<DMatrix<f64>>,
}

impl Gmm {
    pub fn dim(&self) -> usize {
        self.means.first().map(|m| m.len()).unwrap_or(0)
    }

    pub fn components(&self) -> usize {
        self.priors.len()
    }

    /// Checks that every part has the same, expected shape.
    pub fn check(&self) -> Result<(), GmrError> {
        let (k, d) = (self.priors.len(), self.dim());
        if k == 0 || self.means.len() != k || self.covariances.len() != k {
            return Err(GmrError::Shape(format!(
                "{} priors, {} means, {} covariances",
                k,
                self.means.len(),
                self.covariances.len()
            )));
        }
        for (i, (m, c)) in self.means.iter().zip(&self.covariances).enumerate() {
            if m.len() != d || c.nrows() != d || c.ncols() != d {
                return Err(GmrError::Shape(format!(
                    "component {i}: mean {} and covariance {}x{}, expected {d}",
                    m.len(),
                    c.nrows(),
                    c.ncols()
                )));
            }
        }
        if self.priors.iter().any(|p| !(p.is_finite() && *p >= 0.0)) {
            return Err(GmrError::Shape("priors must be finite and >= 0".into()));
        }
        Ok(())
    }
}

/// One component, ready to condition.
#[derive(Debug, Clone)]
struct Part {
    log_prior: f64,
    mu_x: DVector<f64>,
    mu_y: DVector<f64>,
    /// Lower Cholesky factor of Σ_xx.
    l_xx: DMatrix<f64>,
    /// log det Σ_xx.
    log_det_xx: f64,
    /// G = Σ_yx Σ_xx⁻¹.
    gain: DMatrix<f64>,
    /// Σ_yy − G Σ_xy.
    cond_cov: DMatrix<f64>,
    /// Lower Cholesky factor of the conditional covariance (for sampling).
    l_cond: DMatrix<f64>,
}

/// A mixture prepared for conditioning on its first `dx` dimensions.
#[derive(Debug, Clone)]
pub struct Conditioner {
    dx: usize,
    dy: usize,
    parts: Vec<Part>,
}

/// The conditional distribution p(y | x): a mixture again.
#[derive(Debug, Clone, PartialEq)]
pub struct Conditional {
    /// Normalised component weights.
    pub weights: Vec<f64>,
    /// Per-component conditional means.
    pub means: Vec<DVector<f64>>,
    /// The mixture's mean (the point prediction).
    pub mean: DVector<f64>,
}

fn cholesky(m: &DMatrix<f64>, k: usize, what: &'static str) -> Result<DMatrix<f64>, GmrError> {
    m.clone()
        .cholesky()
        .map(|c| c.l())
        .ok_or(GmrError::NotPositiveDefinite { k, what })
}

impl Conditioner {
    /// Precomputes the conditioning of `gmm` on its first `dx` dimensions.
    pub fn new(gmm: &Gmm, dx: usize) -> Result<Self, GmrError> {
        gmm.check()?;
        let d = gmm.dim();
        if dx == 0 || dx >= d {
            return Err(GmrError::Shape(format!(
                "cannot condition {d} dimensions on {dx}"
            )));
        }
        let dy = d - dx;
        let total: f64 = gmm.priors.iter().sum();
        let mut parts = Vec::with_capacity(gmm.components());
        for (k, ((p, mu), cov)) in gmm
            .priors
            .iter()
            .zip(&gmm.means)
            .zip(&gmm.covariances)
            .enumerate()
        {
            let sxx = cov.view((0, 0), (dx, dx)).into_owned();
            let sxy = cov.view((0, dx), (dx, dy)).into_owned();
            let syy = cov.view((dx, dx), (dy, dy)).into_owned();
            let l_xx = cholesky(&sxx, k, "Σ_xx")?;
            let log_det_xx = 2.0 * l_xx.diagonal().iter().map(|v| v.ln()).sum::<f64>();
            // G = Σ_yx Σ_xx⁻¹ = (Σ_xx⁻¹ Σ_xy)ᵀ, by two triangular solves.
            let z = l_xx
                .solve_lower_triangular(&sxy)
                .ok_or(GmrError::NotPositiveDefinite { k, what: "Σ_xx" })?;
            let w = l_xx
                .transpose()
                .solve_upper_triangular(&z)
                .ok_or(GmrError::NotPositiveDefinite { k, what: "Σ_xx" })?;
            let gain = w.transpose();
            // Σ_yy − Σ_yx Σ_xx⁻¹ Σ_xy = Σ_yy − zᵀ z: symmetric by construction.
            let cond_cov = &syy - z.transpose() * &z;
            let l_cond = cholesky(&cond_cov, k, "conditional covariance").or_else(|_| {
                cholesky(
                    &(&cond_cov
                        + DMatrix::identity(dy, dy)
                            * 1e-12
                            * cond_cov.diagonal().max().max(1e-300)),
                    k,
                    "conditional covariance",
                )
            })?;
            parts.push(Part {
                log_prior: (p / total).ln(),
                mu_x: mu.rows(0, dx).into_owned(),
                mu_y: mu.rows(dx, dy).into_owned(),
                l_xx,
                log_det_xx,
                gain,
                cond_cov,
                l_cond,
            });
        }
        Ok(Self { dx, dy, parts })
    }

    pub fn dx(&self) -> usize {
        self.dx
    }

    pub fn dy(&self) -> usize {
        self.dy
    }

    /// Normalised weights of the components given x, in log space.
    fn log_weights(&self, x: &DVector<f64>) -> Vec<f64> {
        let c = self.dx as f64 * (2.0 * std::f64::consts::PI).ln();
        let mut lw: Vec<f64> = self
            .parts
            .iter()
            .map(|p| {
                let r = p
                    .l_xx
                    .solve_lower_triangular(&(x - &p.mu_x))
                    .map(|r| r.norm_squared())
                    .unwrap_or(f64::INFINITY);
                p.log_prior - 0.5 * (c + p.log_det_xx + r)
            })
            .collect();
        let max = lw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let lse = max + lw.iter().map(|v| (v - max).exp()).sum::<f64>().ln();
        for v in &mut lw {
            *v -= lse;
        }
        lw
    }

    /// p(y | x).
    pub fn condition(&self, x: &DVector<f64>) -> Conditional {
        let weights: Vec<f64> = self.log_weights(x).into_iter().map(f64::exp).collect();
        let means: Vec<DVector<f64>> = self
            .parts
            .iter()
            .map(|p| &p.mu_y + &p.gain * (x - &p.mu_x))
            .collect();
        let mut mean = DVector::zeros(self.dy);
        for (w, m) in weights.iter().zip(&means) {
            mean.axpy(*w, m, 1.0);
        }
        Conditional {
            weights,
            means,
            mean,
        }
    }

    /// Conditional means of a batch: `x` is dx × B, the result dy × B. The same arithmetic as
    /// [`Conditioner::condition`], as matrix products over the whole batch.
    pub fn mean_batch(&self, x: &DMatrix<f64>) -> DMatrix<f64> {
        let b = x.ncols();
        let c = self.dx as f64 * (2.0 * std::f64::consts::PI).ln();
        let mut logw = DMatrix::zeros(self.parts.len(), b);
        let mut means = Vec::with_capacity(self.parts.len());
        for (k, p) in self.parts.iter().enumerate() {
            let mut xc = x.clone();
            for mut col in xc.column_iter_mut() {
                col -= &p.mu_x;
            }
            let r = p
                .l_xx
                .solve_lower_triangular(&xc)
                .unwrap_or_else(|| DMatrix::from_element(self.dx, b, f64::INFINITY));
            for (j, col) in r.column_iter().enumerate() {
                logw[(k, j)] = p.log_prior - 0.5 * (c + p.log_det_xx + col.norm_squared());
            }
            let mut m = &p.gain * xc;
            for mut col in m.column_iter_mut() {
                col += &p.mu_y;
            }
            means.push(m);
        }
        let mut out = DMatrix::zeros(self.dy, b);
        for j in 0..b {
            let col = logw.column(j);
            let max = col.max();
            let lse = max + col.iter().map(|v| (v - max).exp()).sum::<f64>().ln();
            for (k, m) in means.iter().enumerate() {
                let w = (logw[(k, j)] - lse).exp();
                out.column_mut(j).axpy(w, &m.column(j), 1.0);
            }
        }
        out
    }

    /// Covariance of the conditional mixture: Σ w_k (C_k + m_k m_kᵀ) − m mᵀ.
    pub fn covariance(&self, c: &Conditional) -> DMatrix<f64> {
        let mut cov = DMatrix::zeros(self.dy, self.dy);
        for ((w, m), p) in c.weights.iter().zip(&c.means).zip(&self.parts) {
            cov += (&p.cond_cov + m * m.transpose()) * *w;
        }
        cov -= &c.mean * c.mean.transpose();
        cov
    }

    /// Per-component conditional covariances (they do not depend on x).
    pub fn component_covariances(&self) -> Vec<&DMatrix<f64>> {
        self.parts.iter().map(|p| &p.cond_cov).collect()
    }

    /// `n` samples of y from p(y | x).
    pub fn sample(&self, c: &Conditional, n: usize, rng: &mut impl Rng) -> Vec<DVector<f64>> {
        (0..n)
            .map(|_| {
                let u: f64 = rng.random();
                let mut acc = 0.0;
                let mut k = c.weights.len() - 1;
                for (i, w) in c.weights.iter().enumerate() {
                    acc += w;
                    if u < acc {
                        k = i;
                        break;
                    }
                }
                let z = DVector::from_fn(self.dy, |_, _| StandardNormal.sample(rng));
                &c.means[k] + &self.parts[k].l_cond * z
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The golden value of the `gmr` package's own tests (test_gmm.py, test_regression).
    #[test]
    fn matches_the_gmr_packages_golden_value() {
        let gmm = Gmm {
            priors: vec![0.5, 0.5],
            means: vec![
                DVector::from_vec(vec![0.0, 1.0]),
                DVector::from_vec(vec![1.0, 2.0]),
            ],
            covariances: vec![DMatrix::identity(2, 2), DMatrix::identity(2, 2)],
        };
        let c = Conditioner::new(&gmm, 1).unwrap();
        let y = c.condition(&DVector::from_vec(vec![0.0])).mean[0];
        assert!((y - 1.37754067).abs() < 1e-8, "{y}");
    }

    #[test]
    fn far_away_inputs_get_finite_weights() {
        let gmm = Gmm {
            priors: vec![0.3, 0.7],
            means: vec![
                DVector::from_vec(vec![0.0, 0.0]),
                DVector::from_vec(vec![1.0, 5.0]),
            ],
            covariances: vec![
                DMatrix::identity(2, 2) * 1e-4,
                DMatrix::identity(2, 2) * 1e-4,
            ],
        };
        let c = Conditioner::new(&gmm, 1).unwrap();
        // Both densities underflow to 0 in linear space here.
        let r = c.condition(&DVector::from_vec(vec![1e3]));
        assert!(r.weights.iter().all(|w| w.is_finite()));
        assert!((r.weights.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(r.weights[1] > 0.99, "{:?}", r.weights);
    }

    #[test]
    fn samples_follow_the_conditional_mixture() {
        use rand::SeedableRng;
        let gmm = Gmm {
            priors: vec![0.4, 0.6],
            means: vec![
                DVector::from_vec(vec![0.0, 0.0, 1.0]),
                DVector::from_vec(vec![1.0, 3.0, -1.0]),
            ],
            covariances: vec![
                DMatrix::from_row_slice(3, 3, &[1.0, 0.5, 0.2, 0.5, 1.0, 0.3, 0.2, 0.3, 1.0]),
                DMatrix::from_row_slice(3, 3, &[1.0, -0.4, 0.0, -0.4, 2.0, 0.5, 0.0, 0.5, 1.5]),
            ],
        };
        let c = Conditioner::new(&gmm, 1).unwrap();
        let cond = c.condition(&DVector::from_vec(vec![0.6]));
        let cov = c.covariance(&cond);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let n = 40_000;
        let s = c.sample(&cond, n, &mut rng);
        let mean = s.iter().fold(DVector::zeros(2), |a, v| a + v) / n as f64;
        let emp = s.iter().fold(DMatrix::zeros(2, 2), |a, v| {
            a + (v - &mean) * (v - &mean).transpose()
        }) / (n - 1) as f64;
        // Monte Carlo error at n = 40000 is about 1 %; 5 sigma bounds.
        assert!(
            (&mean - &cond.mean).amax() < 0.05,
            "{mean} vs {}",
            cond.mean
        );
        assert!((emp - &cov).amax() < 0.08, "{cov}");
        // Same seed, same samples.
        let mut rng2 = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        assert_eq!(c.sample(&cond, 3, &mut rng2), s[..3].to_vec());
    }

    #[test]
    fn wrong_shapes_and_singular_covariances_are_refused() {
        let bad = Gmm {
            priors: vec![1.0],
            means: vec![DVector::zeros(3)],
            covariances: vec![DMatrix::identity(2, 2)],
        };
        assert!(matches!(Conditioner::new(&bad, 1), Err(GmrError::Shape(_))));
        let singular = Gmm {
            priors: vec![1.0],
            means: vec![DVector::zeros(2)],
            covariances: vec![DMatrix::zeros(2, 2)],
        };
        assert!(matches!(
            Conditioner::new(&singular, 1),
            Err(GmrError::NotPositiveDefinite { .. })
        ));
    }
}
