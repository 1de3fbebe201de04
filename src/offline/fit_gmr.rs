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

/// Fits every candidate and returns the best model (by mean validation error) and all tried.
pub fn train(
    train: &[Labelled],
    val: &[Labelled],
    cfg: &TrainConfig,
    progress: &mut dyn FnMut(&str, usize, usize, f64),
) -> Result<(GmrFile, Vec<Candidate>), ModelError> {
    let err = |e: GmrError| ModelError::Gmr {
        path: cfg.name.clone().into(),
        source: e,
    };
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
        for (k, reg) in ks
            .iter()
            .flat_map(|&k| cfg.regs.iter().map(move |&r| (k, r)))
        {
            let t = Instant::now();
            let label = format!("{conv:?} k={k} reg={reg:e}").to_lowercase();
            let fitted = fit(
                &data,
                &FitConfig {
                    components: k,
                    reg,
                    ..cfg.fit.clone()
                },
                &mut |r, it, ll| progress(&label, r, it, ll),
            )
            .map_err(err)?;
            let seconds = t.elapsed().as_secs_f64();
            let val_ll = log_likelihood(&fitted.gmm, &val_data).map_err(err)?;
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
                    val_trajectories: val.len(),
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
            let e = evaluate(&val_trajs, &model as &dyn Predictor);
            let mut file = model.file;
            file.val_ade = e.per_point.iter().map(|m| m.mean).collect();
            tried.push(Candidate {
                convention: conv,
                components: k,
                reg,
                val_ade: e.ade.mean,
                val_log_likelihood: val_ll,
                seconds,
            });
            if best.as_ref().is_none_or(|(a, _)| e.ade.mean < *a) {
                best = Some((e.ade.mean, file));
            }
        }
    }
    let (_, file) = best.ok_or_else(|| err(GmrError::Shape("no candidate".into())))?;
    debug_assert_eq!(file.val_ade.len(), HORIZON);
    Ok((file, tried))
}
