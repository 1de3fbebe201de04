//! `touchdown fit gmr`: fits on training flights, chooses the convention and (with `auto`) the
//! number of components on validation flights, and writes the model file.

use std::time::Instant;

use nalgebra::DMatrix;

use crate::analysis::eval::evaluate;
use crate::analysis::labelled::Labelled;
use crate::core::msg::HORIZON;
use crate::predict::Predictor;
use crate::predict::cv::Cv;
use crate::predict::gmr::GmrError;
use crate::predict::gmr::fit::{FitConfig, RegKind, fit, log_likelihood};
use crate::predict::gmr::model::{Convention, FORMAT, GmrFile, GmrModel, ModelError, Training};

#[derive(Debug, Clone, PartialEq)]
pub enum Components {
    Fixed(usize),
    /// Try these and keep the best on validation.
    Auto(Vec<usize>),
}

#[derive(Debug, Clone)]
pub struct TrainConfig {
    pub name: String,
    pub components: Components,
    pub conventions: Vec<Convention>,
    pub fit: FitConfig,
    /// Covariance regularisations to try, each kind with its grid (the best on validation is
    /// kept).
    pub regs: Vec<(RegKind, Vec<f64>)>,
    pub dt: Option<f64>,
    pub frame: String,
    pub data: Vec<String>,
    pub split: String,
    pub val_flights: Vec<String>,
}

/// One candidate tried, for the log.
#[derive(Debug, Clone)]
pub struct Candidate {
    pub convention: Convention,
    pub components: usize,
    pub reg: f64,
    pub reg_kind: RegKind,
    pub val_ade: f64,
    pub val_log_likelihood: f64,
    pub seconds: f64,
}

fn joint(items: &[Labelled], conv: Convention) -> DMatrix<f64> {
    let cols: Vec<_> = items.iter().map(|l| conv.joint(&l.traj)).collect();
    DMatrix::from_columns(&cols)
}

/// How many times the regularisation grid may be extended past an edge (a decade each).
const MAX_EXTENSIONS: usize = 4;

/// Fits every candidate and returns the best model (by mean validation error) and all tried.
///
/// Each regularisation is relative to the data's variance ([`RegKind`]). When a convention's
/// best candidate of a kind sits at its component count's smallest or largest regularisation
/// tried, that kind's grid is extended a decade past that edge (up to [`MAX_EXTENSIONS`] times)
/// until the chosen value has a worse neighbour on both sides.
pub fn train(
    train: &[Labelled],
    val: &[Labelled],
    cfg: &TrainConfig,
    progress: &mut dyn FnMut(&str, usize, usize, f64),
) -> Result<(GmrFile, Vec<Candidate>), ModelError> {
    let ks = match &cfg.components {
        Components::Fixed(k) => vec![*k],
        Components::Auto(v) => v.clone(),
    };
    let val_trajs: Vec<_> = val.iter().map(|l| l.traj).collect();
    let cv = evaluate(&val_trajs, &Cv { history: 1 } as &dyn Predictor);
    let mut best: Option<(f64, GmrFile)> = None;
    let mut tried = Vec::new();
    for &conv in &cfg.conventions {
        let data = joint(train, conv);
        let val_data = joint(val, conv);
        let mut one = |k: usize,
                       reg: f64,
                       kind: RegKind,
                       tried: &mut Vec<Candidate>,
                       best: &mut Option<(f64, GmrFile)>|
         -> Result<(), ModelError> {
            let (ade, file, cand) = fit_one(
                train, &data, &val_data, &val_trajs, &cv, cfg, conv, k, reg, kind, progress,
            )?;
            tried.push(cand);
            if best.as_ref().is_none_or(|(a, _)| ade < *a) {
                *best = Some((ade, file));
            }
            Ok(())
        };
        for (kind, grid) in &cfg.regs {
            let kind = *kind;
            for &k in &ks {
                for &reg in grid {
                    one(k, reg, kind, &mut tried, &mut best)?;
                }
            }
            let mine = |c: &&Candidate| c.convention == conv && c.reg_kind == kind;
            for _ in 0..MAX_EXTENSIONS {
                let Some((k, reg)) = best_of(&tried, mine) else {
                    break;
                };
                let regs: Vec<f64> = tried
                    .iter()
                    .filter(mine)
                    .filter(|c| c.components == k)
                    .map(|c| c.reg)
                    .collect();
                let lo = regs.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = regs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let next = if reg <= lo && reg > 0.0 {
                    decade(reg, -1)
                } else if reg >= hi {
                    decade(reg, 1)
                } else {
                    break;
                };
                one(k, next, kind, &mut tried, &mut best)?;
            }
            // Decades are coarse (on the linear set 3e-4 beats both 1e-4 and 1e-3 by 0.1 m):
            // once bracketed, the best is refined by a half-decade step to each side.
            if let Some((k, reg)) = best_of(&tried, mine)
                && reg > 0.0
            {
                for r in [half_decade(reg, -1), half_decade(reg, 1)] {
                    let seen = tried
                        .iter()
                        .filter(mine)
                        .any(|c| c.components == k && c.reg == r);
                    if !seen {
                        one(k, r, kind, &mut tried, &mut best)?;
                    }
                }
            }
        }
    }
    let (_, file) = best.ok_or_else(|| ModelError::Gmr {
        path: cfg.name.clone().into(),
        source: GmrError::Shape("no candidate".into()),
    })?;
    debug_assert_eq!(file.val_ade.len(), HORIZON);
    Ok((file, tried))
}

/// The (components, reg) of the candidate with the lowest validation error among `which`.
fn best_of(tried: &[Candidate], which: impl Fn(&&Candidate) -> bool) -> Option<(usize, f64)> {
    tried
        .iter()
        .filter(which)
        .min_by(|a, b| a.val_ade.total_cmp(&b.val_ade))
        .map(|c| (c.components, c.reg))
}

/// `reg` moved `by` decades, keeping its digits (3e-4 → 3e-5, not 2.9999999999999997e-5), so
/// the tried values and the model's version read as typed.
fn decade(reg: f64, by: i32) -> f64 {
    let moved = reg * 10f64.powi(by);
    format!("{moved:.12e}").parse().unwrap_or(moved)
}

/// Half a decade (a factor of about 3) up or down: 1e-4 → 3e-4 or 3e-5, 3e-4 → 1e-3 or 1e-4.
fn half_decade(reg: f64, by: i32) -> f64 {
    let e = reg.log10().floor();
    let mantissa = reg / 10f64.powf(e);
    // On the grid 1, 3, 10, … stay on it; elsewhere step by 3.
    let moved = match (
        by > 0,
        (mantissa - 1.0).abs() < 1e-9,
        (mantissa - 3.0).abs() < 1e-9,
    ) {
        (true, true, _) => 3.0 * 10f64.powf(e),
        (true, _, true) => 10f64.powf(e + 1.0),
        (false, true, _) => 3.0 * 10f64.powf(e - 1.0),
        (false, _, true) => 10f64.powf(e),
        (true, _, _) => reg * 3.0,
        (false, _, _) => reg / 3.0,
    };
    format!("{moved:.12e}").parse().unwrap_or(moved)
}

/// Fits one candidate and scores it on the validation trajectories.
#[allow(clippy::too_many_arguments)]
fn fit_one(
    train: &[Labelled],
    data: &DMatrix<f64>,
    val_data: &DMatrix<f64>,
    val_trajs: &[crate::core::trajectory::Trajectory],
    cv: &crate::analysis::eval::ModelEval,
    cfg: &TrainConfig,
    conv: Convention,
    k: usize,
    reg: f64,
    reg_kind: RegKind,
    progress: &mut dyn FnMut(&str, usize, usize, f64),
) -> Result<(f64, GmrFile, Candidate), ModelError> {
    let err = |e: GmrError| ModelError::Gmr {
        path: cfg.name.clone().into(),
        source: e,
    };
    let t = Instant::now();
    let label = format!("{conv:?} k={k} reg={reg:e} {reg_kind:?}").to_lowercase();
    let fitted = fit(
        data,
        &FitConfig {
            components: k,
            reg,
            reg_kind,
            ..cfg.fit.clone()
        },
        &mut |r, it, ll| progress(&label, r, it, ll),
    )
    .map_err(err)?;
    let seconds = t.elapsed().as_secs_f64();
    let val_ll = log_likelihood(&fitted.gmm, val_data).map_err(err)?;
    let (priors, means, covariances) = GmrFile::from_gmm(&fitted.gmm);
    let file = GmrFile {
        format: FORMAT.to_string(),
        name: cfg.name.clone(),
        version: match reg_kind {
            RegKind::PerDimension => format!("{}-{conv:?}-k{k}-reg{reg:e}", cfg.name),
            RegKind::Isotropic => format!("{}-{conv:?}-k{k}-isoreg{reg:e}", cfg.name),
        }
        .to_lowercase(),
        dt: cfg.dt,
        frame: cfg.frame.clone(),
        convention: conv,
        training: Training {
            data: cfg.data.clone(),
            split: cfg.split.clone(),
            train_trajectories: train.len(),
            val_trajectories: val_trajs.len(),
            val_flights: cfg.val_flights.clone(),
            train_flights: train
                .iter()
                .map(|l| &l.flight)
                .collect::<std::collections::BTreeSet<_>>()
                .len(),
            reg,
            reg_kind,
            restarts: cfg.fit.restarts,
            seed: cfg.fit.seed,
            fit_seconds: seconds,
        },
        components: k,
        log_likelihood: fitted.log_likelihood,
        val_log_likelihood: val_ll,
        val_ade: Vec::new(),
        val_ade_cv: cv.per_point.iter().map(|m| m.mean).collect(),
        priors,
        means,
        covariances,
    };
    let model = GmrModel::from_file(file, std::path::Path::new(&cfg.name))?;
    let e = evaluate(val_trajs, &model as &dyn Predictor);
    let mut file = model.file;
    file.val_ade = e.per_point.iter().map(|m| m.mean).collect();
    let cand = Candidate {
        convention: conv,
        components: k,
        reg,
        reg_kind,
        val_ade: e.ade.mean,
        val_log_likelihood: val_ll,
        seconds,
    };
    Ok((e.ade.mean, file, cand))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Straight descents with noisy speeds: a one-component mixture fits them.
    fn set(n: usize, seed: u64) -> Vec<Labelled> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|i| {
                let v: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                let p0: [f64; 3] = std::array::from_fn(|_| rng.random_range(-5.0..5.0));
                Labelled {
                    flight: format!("f{i}"),
                    traj: std::array::from_fn(|t| {
                        std::array::from_fn(|a| {
                            p0[a] + v[a] * t as f64 + rng.random_range(-0.05..0.05)
                        })
                    }),
                }
            })
            .collect()
    }

    fn config(regs: Vec<(RegKind, Vec<f64>)>) -> TrainConfig {
        TrainConfig {
            name: "test".into(),
            components: Components::Fixed(1),
            conventions: vec![Convention::Absolute],
            fit: FitConfig {
                restarts: 1,
                max_iter: 50,
                ..FitConfig::default()
            },
            regs,
            dt: Some(1.0),
            frame: "site-enu".into(),
            data: vec![],
            split: "test".into(),
            val_flights: vec![],
        }
    }

    #[test]
    fn a_decade_keeps_the_digits() {
        assert_eq!(decade(3e-4, -1), 3e-5);
        assert_eq!(decade(3e-4, 1), 3e-3);
        assert_eq!(format!("{:e}", decade(1e-4, -1)), "1e-5");
        assert_eq!(half_decade(1e-4, 1), 3e-4);
        assert_eq!(half_decade(1e-4, -1), 3e-5);
        assert_eq!(half_decade(3e-4, 1), 1e-3);
        assert_eq!(half_decade(3e-4, -1), 1e-4);
        assert_eq!(half_decade(1.0, 1), 3.0);
    }

    /// Whatever the grid, each kind's best regularisation ends with a tried neighbour on each
    /// side (or the extension budget spent), so it is never the grid's edge by construction.
    #[test]
    fn the_grid_is_extended_past_the_edge_the_best_lands_on() {
        let (train_set, val_set) = (set(300, 1), set(100, 2));
        let kinds = [RegKind::PerDimension, RegKind::Isotropic];
        for grid in [vec![10.0], vec![1e-6], vec![1e-3, 1e-2]] {
            let (file, tried) = train(
                &train_set,
                &val_set,
                &config(kinds.iter().map(|k| (*k, grid.clone())).collect()),
                &mut |_, _, _, _| {},
            )
            .expect("fits");
            for kind in kinds {
                let of: Vec<&Candidate> = tried.iter().filter(|c| c.reg_kind == kind).collect();
                let chosen = of
                    .iter()
                    .min_by(|a, b| a.val_ade.total_cmp(&b.val_ade))
                    .expect("tried")
                    .reg;
                let below = of.iter().any(|c| c.reg < chosen);
                let above = of.iter().any(|c| c.reg > chosen);
                // Past the grid: decades until bracketed, then half a decade to each side.
                let extended = of.len() - grid.len();
                assert!(
                    (below && above) || extended >= MAX_EXTENSIONS,
                    "{kind:?} grid {grid:?}: chose {chosen:e} of {of:?}"
                );
                assert!(extended <= MAX_EXTENSIONS + 2, "{of:?}");
                let best_k = of
                    .iter()
                    .min_by(|a, b| a.val_ade.total_cmp(&b.val_ade))
                    .expect("tried")
                    .components;
                let near = |r: f64| of.iter().any(|c| c.components == best_k && c.reg == r);
                assert!(
                    near(half_decade(chosen, 1)) || near(half_decade(chosen, -1)),
                    "{kind:?}: {chosen:e} not refined in {of:?}"
                );
            }
            let best = tried
                .iter()
                .min_by(|a, b| a.val_ade.total_cmp(&b.val_ade))
                .expect("tried");
            assert_eq!(
                (best.reg, best.reg_kind),
                (file.training.reg, file.training.reg_kind)
            );
        }
    }
}
