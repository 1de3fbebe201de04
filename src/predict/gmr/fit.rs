//! Fitting a Gaussian mixture by expectation–maximisation.
//!
//! Full covariances; k-means++ initialisation refined by a few Lloyd iterations; a
//! regularisation added to every covariance's diagonal so no component collapses. [`RegKind`]
//! chooses the units the fit works in: each dimension standardised (so the floor is a share of
//! each dimension's variance), or the data's own (one floor for all, a share of the mean
//! variance); the result is always in the data's units. Several
//! restarts, keeping the best log-likelihood; convergence when the mean log-likelihood per
//! sample improves by less than `tol`. Deterministic: restart r uses seed `seed + r`.

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use serde::{Deserialize, Serialize};

use super::{Gmm, GmrError};

/// What a fit's `reg` is a share of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegKind {
    /// `reg` × each dimension's own variance is added to that dimension: tight dimensions
    /// (a window's first heights, say) get a tiny floor and wide ones a large one.
    #[default]
    PerDimension,
    /// `reg` × the mean variance over dimensions is added to every dimension alike, the same
    /// amount in the data's units (m²), and the fit (k-means++ distances too) works in those
    /// units, as scikit-learn's `GaussianMixture` with `reg_covar` does. On the simulated sets,
    /// whose variances span four decades, this is what a well-tuned mixture needs (issue 15).
    Isotropic,
}

#[derive(Debug, Clone, PartialEq)]
pub struct FitConfig {
    pub components: usize,
    pub restarts: usize,
    pub max_iter: usize,
    pub tol: f64,
    pub reg: f64,
    pub reg_kind: RegKind,
    pub seed: u64,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            components: 4,
            restarts: 3,
            max_iter: 300,
            tol: 1e-6,
            reg: 1e-4,
            reg_kind: RegKind::PerDimension,
            seed: 0,
        }
    }
}

#[derive(Debug, Clone)]
pub struct Fitted {
    pub gmm: Gmm,
    /// Mean log-likelihood per sample, in the data's units.
    pub log_likelihood: f64,
    pub iterations: usize,
    pub converged: bool,
}

/// Progress of a fit: (restart, iteration, mean log-likelihood in standardised units).
pub type Progress<'a> = &'a mut dyn FnMut(usize, usize, f64);

/// Fits `cfg.components` Gaussians to the columns of `data` (dimensions × samples).
pub fn fit(data: &DMatrix<f64>, cfg: &FitConfig, progress: Progress) -> Result<Fitted, GmrError> {
    let (d, n) = data.shape();
    let k = cfg.components;
    if k == 0 || n < k {
        return Err(GmrError::Shape(format!(
            "{n} samples cannot fit {k} components"
        )));
    }
    let mean = DVector::from_fn(d, |i, _| data.row(i).mean());
    let var = DVector::from_fn(d, |i, _| data.row(i).variance());
    let (scale, reg) = match cfg.reg_kind {
        // A constant dimension (the last observed point, relative to itself) keeps its units.
        RegKind::PerDimension => (
            var.map(|v| {
                let s = v.sqrt();
                if s > 0.0 && s.is_finite() { s } else { 1.0 }
            }),
            cfg.reg,
        ),
        // In the data's own units, k-means++ distances too, as scikit-learn fits.
        RegKind::Isotropic => (
            DVector::from_element(d, 1.0),
            cfg.reg * var.iter().filter(|v| v.is_finite()).sum::<f64>() / d as f64,
        ),
    };
    let mut z = data.clone();
    for mut col in z.column_iter_mut() {
        col -= &mean;
        col.component_div_assign(&scale);
    }
    let mut best: Option<(Gmm, f64, usize, bool)> = None;
    for r in 0..cfg.restarts.max(1) {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_add(r as u64));
        let mut gmm = init(&z, k, reg, &mut rng);
        let mut ll = f64::NEG_INFINITY;
        let mut converged = false;
        let mut iters = 0;
        for it in 0..cfg.max_iter {
            iters = it + 1;
            let (resp, new_ll) = e_step(&z, &gmm)?;
            gmm = m_step(&z, &resp, reg);
            progress(r, it, new_ll);
            if (new_ll - ll).abs() < cfg.tol {
                ll = new_ll;
                converged = true;
                break;
            }
            ll = new_ll;
        }
        if best.as_ref().is_none_or(|b| ll > b.1) {
            best = Some((gmm, ll, iters, converged));
        }
    }
    let (gmm, ll, iterations, converged) = best.ok_or_else(|| GmrError::Shape("no fit".into()))?;
    // Back to the data's units: μ = s ⊙ μ' + m, Σ = S Σ' S; log-likelihood shifts by −Σ log s.
    let s = DMatrix::from_diagonal(&scale);
    let gmm = Gmm {
        priors: gmm.priors,
        means: gmm
            .means
            .iter()
            .map(|m| m.component_mul(&scale) + &mean)
            .collect(),
        covariances: gmm.covariances.iter().map(|c| &s * c * &s).collect(),
    };
    let log_likelihood = ll - scale.iter().map(|v| v.ln()).sum::<f64>();
    Ok(Fitted {
        gmm,
        log_likelihood,
        iterations,
        converged,
    })
}

/// k-means++ seeding, 10 Lloyd iterations, then one M-step on the hard assignment.
fn init(z: &DMatrix<f64>, k: usize, reg: f64, rng: &mut impl Rng) -> Gmm {
    let n = z.ncols();
    let mut centers: Vec<DVector<f64>> = vec![z.column(rng.random_range(0..n)).into_owned()];
    let mut d2: Vec<f64> = (0..n)
        .map(|i| (z.column(i) - &centers[0]).norm_squared())
        .collect();
    while centers.len() < k {
        let total: f64 = d2.iter().sum();
        let mut u = rng.random::<f64>() * total;
        let mut pick = n - 1;
        for (i, v) in d2.iter().enumerate() {
            if u < *v {
                pick = i;
                break;
            }
            u -= v;
        }
        let c = z.column(pick).into_owned();
        for (i, v) in d2.iter_mut().enumerate() {
            *v = v.min((z.column(i) - &c).norm_squared());
        }
        centers.push(c);
    }
    let mut assign = vec![0usize; n];
    for _ in 0..10 {
        for (i, a) in assign.iter_mut().enumerate() {
            let col = z.column(i);
            *a = (0..k)
                .min_by(|&p, &q| {
                    (col - &centers[p])
                        .norm_squared()
                        .total_cmp(&(col - &centers[q]).norm_squared())
                })
                .unwrap_or(0);
        }
        for (c, center) in centers.iter_mut().enumerate() {
            let members: Vec<usize> = (0..n).filter(|&i| assign[i] == c).collect();
            if !members.is_empty() {
                *center = members
                    .iter()
                    .map(|&i| z.column(i).into_owned())
                    .sum::<DVector<f64>>()
                    / members.len() as f64;
            }
        }
    }
    let mut resp = DMatrix::zeros(n, k);
    for (i, a) in assign.iter().enumerate() {
        resp[(i, *a)] = 1.0;
    }
    m_step(z, &resp, reg)
}

/// Responsibilities (samples × components) and the mean log-likelihood per sample.
fn e_step(z: &DMatrix<f64>, gmm: &Gmm) -> Result<(DMatrix<f64>, f64), GmrError> {
    let (d, n) = z.shape();
    let k = gmm.components();
    let c = d as f64 * (2.0 * std::f64::consts::PI).ln();
    let mut logp = DMatrix::zeros(n, k);
    for j in 0..k {
        let l = gmm.covariances[j]
            .clone()
            .cholesky()
            .ok_or(GmrError::NotPositiveDefinite {
                k: j,
                what: "covariance",
            })?
            .l();
        let log_det = 2.0 * l.diagonal().iter().map(|v| v.ln()).sum::<f64>();
        let mut xc = z.clone();
        for mut col in xc.column_iter_mut() {
            col -= &gmm.means[j];
        }
        let y = l
            .solve_lower_triangular(&xc)
            .ok_or(GmrError::NotPositiveDefinite {
                k: j,
                what: "covariance",
            })?;
        let lp = gmm.priors[j].max(1e-300).ln() - 0.5 * (c + log_det);
        for (i, col) in y.column_iter().enumerate() {
            logp[(i, j)] = lp - 0.5 * col.norm_squared();
        }
    }
    let mut total = 0.0;
    for mut row in logp.row_iter_mut() {
        let max = row.max();
        let lse = max + row.iter().map(|v| (v - max).exp()).sum::<f64>().ln();
        total += lse;
        for v in row.iter_mut() {
            *v = (*v - lse).exp();
        }
    }
    Ok((logp, total / n as f64))
}

/// Weighted means and covariances from responsibilities, `reg` added to each diagonal.
fn m_step(z: &DMatrix<f64>, resp: &DMatrix<f64>, reg: f64) -> Gmm {
    let (d, n) = z.shape();
    let k = resp.ncols();
    let mut gmm = Gmm {
        priors: Vec::with_capacity(k),
        means: Vec::with_capacity(k),
        covariances: Vec::with_capacity(k),
    };
    for j in 0..k {
        let r = resp.column(j);
        let nk = r.sum().max(1e-10);
        let mu = (z * r) / nk;
        let mut w = z.clone();
        for (i, mut col) in w.column_iter_mut().enumerate() {
            col -= &mu;
            col *= r[i].sqrt();
        }
        let mut cov = (&w * w.transpose()) / nk;
        for i in 0..d {
            cov[(i, i)] += reg;
        }
        gmm.priors.push(nk / n as f64);
        gmm.means.push(mu);
        gmm.covariances.push(cov);
    }
    gmm
}

/// Mean log-likelihood per sample of the columns of `data` under `gmm`.
pub fn log_likelihood(gmm: &Gmm, data: &DMatrix<f64>) -> Result<f64, GmrError> {
    e_step(data, gmm).map(|(_, ll)| ll)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn recovers_two_separated_clusters_deterministically() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let n = 400;
        let data = DMatrix::from_fn(2, n, |i, j| {
            let center = if j % 4 == 0 { [5.0, -3.0] } else { [-1.0, 2.0] };
            let s: f64 = StandardNormal.sample(&mut rng);
            center[i] + 0.5 * s
        });
        let cfg = FitConfig {
            components: 2,
            restarts: 2,
            seed: 3,
            ..FitConfig::default()
        };
        let a = fit(&data, &cfg, &mut |_, _, _| {}).unwrap();
        let b = fit(&data, &cfg, &mut |_, _, _| {}).unwrap();
        assert_eq!(a.gmm, b.gmm, "same seed, same fit");
        assert!(a.converged);
        let small = if a.gmm.priors[0] < a.gmm.priors[1] {
            0
        } else {
            1
        };
        assert!(
            (a.gmm.priors[small] - 0.25).abs() < 0.01,
            "{:?}",
            a.gmm.priors
        );
        assert!(
            (a.gmm.means[small][0] - 5.0).abs() < 0.15
                && (a.gmm.means[small][1] + 3.0).abs() < 0.15
        );
        assert!((a.gmm.covariances[small][(0, 0)] - 0.25).abs() < 0.08);
        // The log-likelihood is in the data's units: it matches a direct evaluation.
        let direct = log_likelihood(&a.gmm, &data).unwrap();
        assert!(
            (direct - a.log_likelihood).abs() < 1e-4,
            "{direct} vs {}",
            a.log_likelihood
        );
    }

    /// With one component the fit is the sample covariance plus the floor, so each kind's
    /// floor can be read off the diagonal, in the data's units.
    #[test]
    fn each_regularisation_kind_adds_its_floor_in_the_data_units() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        // The last dimension is constant, as the last observed point is in relative windows.
        let spread = [0.1, 1.0, 30.0, 0.0];
        let data = DMatrix::from_fn(4, 500, |i, _| {
            let s: f64 = StandardNormal.sample(&mut rng);
            spread[i] * s
        });
        let var: Vec<f64> = (0..4).map(|i| data.row(i).variance()).collect();
        let mean_var = var.iter().sum::<f64>() / 4.0;
        let r = 0.01;
        for kind in [RegKind::PerDimension, RegKind::Isotropic] {
            let cfg = FitConfig {
                components: 1,
                restarts: 1,
                reg: r,
                reg_kind: kind,
                ..FitConfig::default()
            };
            let f = fit(&data, &cfg, &mut |_, _, _| {}).unwrap();
            for (i, v) in var.iter().enumerate() {
                let want = match kind {
                    // A constant dimension keeps its units: the share is of 1.
                    RegKind::PerDimension if *v == 0.0 => r,
                    RegKind::PerDimension => v * (1.0 + r),
                    RegKind::Isotropic => v + r * mean_var,
                };
                let got = f.gmm.covariances[0][(i, i)];
                assert!(
                    (got - want).abs() < 1e-9 * want,
                    "{kind:?} dim {i}: {got} vs {want}"
                );
            }
        }
    }
}
