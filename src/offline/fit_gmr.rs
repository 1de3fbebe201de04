//! `touchdown fit gmr`: fits on training flights, chooses the convention and (with `auto`) the
//! number of components on validation flights, and writes the model file.

use std::time::Instant;

use nalgebra::DMatrix;

use crate::core::msg::HORIZON;
use crate::offline::eval::evaluate;
use crate::offline::labelled::Labelled;
use crate::predict::Predictor;
use crate::predict::cv::Cv;
use crate::predict::gmr::GmrError;
use crate::predict::gmr::fit::{FitConfig, fit, log_likelihood};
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
    /// Covariance regularisations to try (the best on validation is kept).
    pub regs: Vec<f64>,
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
/// The regularisation is in standardised units, so relative to each dimension's variance. When
/// a convention's best candidate sits at its component count's smallest or largest
/// regularisation tried, the grid is extended a decade past that edge (up to
/// [`MAX_EXTENSIONS`] times) until the chosen value has a worse neighbour on both sides.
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
                       tried: &mut Vec<Candidate>,
                       best: &mut Option<(f64, GmrFile)>|
         -> Result<(), ModelError> {
            let (ade, file, cand) = fit_one(
                train, &data, &val_data, &val_trajs, &cv, cfg, conv, k, reg, progress,
            )?;
            tried.push(cand);
            if best.as_ref().is_none_or(|(a, _)| ade < *a) {
                *best = Some((ade, file));
            }
            Ok(())
        };
        for &k in &ks {
            for &reg in &cfg.regs {
                one(k, reg, &mut tried, &mut best)?;
            }
        }
        for _ in 0..MAX_EXTENSIONS {
            let Some((k, reg)) = tried
                .iter()
                .filter(|c| c.convention == conv)
                .min_by(|a, b| a.val_ade.total_cmp(&b.val_ade))
                .map(|c| (c.components, c.reg))
            else {
                break;
            };
            let regs: Vec<f64> = tried
                .iter()
                .filter(|c| c.convention == conv && c.components == k)
                .map(|c| c.reg)
                .collect();
            let lo = regs.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = regs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let next = if reg <= lo && reg > 0.0 {
                reg / 10.0
            } else if reg >= hi {
                reg * 10.0
            } else {
                break;
            };
            one(k, next, &mut tried, &mut best)?;
        }
    }
    let (_, file) = best.ok_or_else(|| ModelError::Gmr {
        path: cfg.name.clone().into(),
        source: GmrError::Shape("no candidate".into()),
    })?;
    debug_assert_eq!(file.val_ade.len(), HORIZON);
    Ok((file, tried))
}

/// Fits one candidate and scores it on the validation trajectories.
#[allow(clippy::too_many_arguments)]
fn fit_one(
    train: &[Labelled],
    data: &DMatrix<f64>,
    val_data: &DMatrix<f64>,
    val_trajs: &[crate::core::trajectory::Trajectory],
    cv: &crate::offline::eval::ModelEval,
    cfg: &TrainConfig,
    conv: Convention,
    k: usize,
    reg: f64,
    progress: &mut dyn FnMut(&str, usize, usize, f64),
) -> Result<(f64, GmrFile, Candidate), ModelError> {
    let err = |e: GmrError| ModelError::Gmr {
        path: cfg.name.clone().into(),
        source: e,
    };
    let t = Instant::now();
    let label = format!("{conv:?} k={k} reg={reg:e}").to_lowercase();
    let fitted = fit(
        data,
        &FitConfig {
            components: k,
            reg,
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
        version: format!("{}-{conv:?}-k{k}-reg{reg:e}", cfg.name).to_lowercase(),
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

    fn config(regs: Vec<f64>) -> TrainConfig {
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

    /// Whatever the grid, the chosen regularisation ends with a tried neighbour on each side
    /// (or the extension budget spent), so it is never the grid's edge by construction.
    #[test]
    fn the_grid_is_extended_past_the_edge_the_best_lands_on() {
        let (train_set, val_set) = (set(300, 1), set(100, 2));
        for grid in [vec![10.0], vec![1e-6], vec![1e-3, 1e-2]] {
            let (file, tried) = train(
                &train_set,
                &val_set,
                &config(grid.clone()),
                &mut |_, _, _, _| {},
            )
            .expect("fits");
            let chosen = file.training.reg;
            let regs: Vec<f64> = tried.iter().map(|c| c.reg).collect();
            let below = regs.iter().any(|r| *r < chosen);
            let above = regs.iter().any(|r| *r > chosen);
            let extended = regs.len() - grid.len();
            assert!(
                (below && above) || extended == MAX_EXTENSIONS,
                "grid {grid:?}: chose {chosen:e} of {regs:?}"
            );
            // The extension only went where the best was.
            assert!(extended <= MAX_EXTENSIONS, "{regs:?}");
            let best = tried
                .iter()
                .min_by(|a, b| a.val_ade.total_cmp(&b.val_ade))
                .expect("tried");
            assert_eq!(best.reg, chosen);
        }
    }
}
