//! GMR model files (`models/<name>/gmr.json`, format `touchdown.gmr.v1`) and prediction with them.
//!
//! The mixture is over the joint vector of one trajectory, in one of two conventions:
//! - `absolute`: x = the 10 observed points (30 numbers), y = the 10 future points (30);
//! - `relative`: everything minus the last observed point, so x = the first 9 observed points
//!   (27; the last is always 0) and y = the future (30), and the prediction is added back.
//!
//! The file also records dt (seconds a step; absent for windows that were not sampled on a fixed
//! step), the frame, the data and split it was fitted on, and its validation errors.

use std::path::{Path, PathBuf};

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::fit::RegKind;
use super::{Conditional, Conditioner, Gmm, GmrError};
use crate::core::msg::{HORIZON, Point};
use crate::core::trajectory::{Trajectory, split};

pub const FORMAT: &str = "touchdown.gmr.v1";

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Convention {
    Absolute,
    Relative,
}

impl Convention {
    pub fn dx(self) -> usize {
        match self {
            Convention::Absolute => 3 * HORIZON,
            Convention::Relative => 3 * (HORIZON - 1),
        }
    }

    pub fn dim(self) -> usize {
        self.dx() + 3 * HORIZON
    }

    /// The observed part of a trajectory as the model's x, and the origin added back to y.
    pub fn x(self, obs: &[Point; HORIZON]) -> (DVector<f64>, Point) {
        match self {
            Convention::Absolute => (
                DVector::from_iterator(self.dx(), obs.iter().flatten().copied()),
                [0.0; 3],
            ),
            Convention::Relative => {
                let o = obs[HORIZON - 1];
                let it = obs[..HORIZON - 1]
                    .iter()
                    .flat_map(|p| (0..3).map(move |a| p[a] - o[a]));
                (DVector::from_iterator(self.dx(), it), o)
            }
        }
    }

    /// A whole trajectory as the joint vector [x, y].
    pub fn joint(self, t: &Trajectory) -> DVector<f64> {
        let (obs, fut) = split(t);
        let (x, o) = self.x(&obs);
        let y = fut.iter().flat_map(|p| (0..3).map(move |a| p[a] - o[a]));
        DVector::from_iterator(self.dim(), x.iter().copied().chain(y))
    }
}

/// What a model was fitted on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Training {
    /// Input files.
    pub data: Vec<String>,
    /// How train and validation were split, in words.
    pub split: String,
    pub train_trajectories: usize,
    pub val_trajectories: usize,
    /// Flights in the validation part (every other flight was used for fitting).
    pub val_flights: Vec<String>,
    pub train_flights: usize,
    pub reg: f64,
    /// What `reg` is a share of; files from before issue 15 are `per_dimension`.
    #[serde(default)]
    pub reg_kind: RegKind,
    pub restarts: usize,
    pub seed: u64,
    pub fit_seconds: f64,
}

/// A GMR model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GmrFile {
    pub format: String,
    pub name: String,
    pub version: String,
    /// Seconds per step; `None` for windows without a fixed step (they cannot run live).
    pub dt: Option<f64>,
    pub frame: String,
    pub convention: Convention,
    pub training: Training,
    pub components: usize,
    /// Mean log-likelihood per training trajectory.
    pub log_likelihood: f64,
    pub val_log_likelihood: f64,
    /// Validation error per point of the conditional mean, and of constant velocity beside it.
    pub val_ade: Vec<f64>,
    pub val_ade_cv: Vec<f64>,
    pub priors: Vec<f64>,
    pub means: Vec<Vec<f64>>,
    /// Row-major, dim × dim each.
    pub covariances: Vec<Vec<f64>>,
}

#[derive(Debug, Error)]
pub enum ModelError {
    #[error("{path}: {why}")]
    Read { path: PathBuf, why: String },
    #[error("{path}: not a GMR model: {why}")]
    Format { path: PathBuf, why: String },
    #[error("{path}: {source}")]
    Gmr { path: PathBuf, source: GmrError },
}

impl GmrFile {
    pub fn gmm(&self) -> Gmm {
        let d = self.means.first().map(Vec::len).unwrap_or(0);
        Gmm {
            priors: self.priors.clone(),
            means: self
                .means
                .iter()
                .map(|m| DVector::from_vec(m.clone()))
                .collect(),
            covariances: self
                .covariances
                .iter()
                .map(|c| DMatrix::from_row_slice(d, d, c))
                .collect(),
        }
    }

    pub fn from_gmm(gmm: &Gmm) -> (Vec<f64>, Vec<Vec<f64>>, Vec<Vec<f64>>) {
        (
            gmm.priors.clone(),
            gmm.means
                .iter()
                .map(|m| m.iter().copied().collect())
                .collect(),
            gmm.covariances
                .iter()
                .map(|c| c.transpose().iter().copied().collect())
                .collect(),
        )
    }

    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        let err = |e: &dyn std::fmt::Display| ModelError::Read {
            path: path.to_path_buf(),
            why: e.to_string(),
        };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| err(&e))?;
        }
        let text = serde_json::to_string(self).map_err(|e| err(&e))?;
        std::fs::write(path, text).map_err(|e| err(&e))
    }
}

/// A loaded, checked model, ready to predict.
#[derive(Debug, Clone)]
pub struct GmrModel {
    pub file: GmrFile,
    pub path: PathBuf,
    cond: Conditioner,
}

impl GmrModel {
    /// Reads and checks a model file: format, dimensions, positive-definite covariances.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|e| ModelError::Read {
            path: path.to_path_buf(),
            why: e.to_string(),
        })?;
        let file: GmrFile = serde_json::from_str(&text).map_err(|e| ModelError::Format {
            path: path.to_path_buf(),
            why: e.to_string(),
        })?;
        Self::from_file(file, path)
    }

    pub fn from_file(file: GmrFile, path: &Path) -> Result<Self, ModelError> {
        let bad = |why: String| ModelError::Format {
            path: path.to_path_buf(),
            why,
        };
        if file.format != FORMAT {
            return Err(bad(format!(
                "format {:?}, expected {FORMAT:?}",
                file.format
            )));
        }
        let want = file.convention.dim();
        if let Some(m) = file.means.iter().find(|m| m.len() != want) {
            return Err(bad(format!(
                "means have {} dimensions; a {:?} model of {HORIZON}+{HORIZON} points has {want}",
                m.len(),
                file.convention
            )));
        }
        if let Some(c) = file.covariances.iter().find(|c| c.len() != want * want) {
            return Err(bad(format!(
                "a covariance has {} numbers, expected {want}x{want}",
                c.len()
            )));
        }
        if file.priors.len() != file.components {
            return Err(bad(format!(
                "{} priors for {} components",
                file.priors.len(),
                file.components
            )));
        }
        if let Some(dt) = file.dt
            && !(dt.is_finite() && dt > 0.0)
        {
            return Err(bad(format!("dt = {dt} must be > 0")));
        }
        let cond = Conditioner::new(&file.gmm(), file.convention.dx()).map_err(|source| {
            ModelError::Gmr {
                path: path.to_path_buf(),
                source,
            }
        })?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
            cond,
        })
    }

    pub fn conditioner(&self) -> &Conditioner {
        &self.cond
    }

    /// The conditional distribution of the future given `obs`, and the origin of its y.
    pub fn condition(&self, obs: &[Point; HORIZON]) -> (Conditional, Point) {
        let (x, o) = self.file.convention.x(obs);
        (self.cond.condition(&x), o)
    }

    /// Converts a y vector (relative to `origin`) to 10 points.
    pub fn points(y: &DVector<f64>, origin: Point) -> [Point; HORIZON] {
        std::array::from_fn(|k| std::array::from_fn(|a| y[3 * k + a] + origin[a]))
    }

    /// Point prediction (conditional mean).
    pub fn predict(&self, obs: &[Point; HORIZON]) -> [Point; HORIZON] {
        let (c, o) = self.condition(obs);
        Self::points(&c.mean, o)
    }

    /// Point predictions of many windows at once (see [`Conditioner::mean_batch`]).
    pub fn predict_batch(&self, obs: &[[Point; HORIZON]]) -> Vec<[Point; HORIZON]> {
        let conv = self.file.convention;
        let xs: Vec<(DVector<f64>, Point)> = obs.iter().map(|o| conv.x(o)).collect();
        if xs.is_empty() {
            return Vec::new();
        }
        let x = DMatrix::from_fn(conv.dx(), xs.len(), |i, j| xs[j].0[i]);
        let y = self.cond.mean_batch(&x);
        xs.iter()
            .enumerate()
            .map(|(j, (_, o))| Self::points(&y.column(j).into_owned(), *o))
            .collect()
    }

    /// The 3x3 blocks of the conditional covariance, one per future point, row-major.
    pub fn point_covariances(&self, c: &Conditional) -> Vec<[f64; 9]> {
        let cov = self.cond.covariance(c);
        (0..HORIZON)
            .map(|k| std::array::from_fn(|i| cov[(3 * k + i / 3, 3 * k + i % 3)]))
            .collect()
    }
}

impl super::super::Predictor for GmrModel {
    fn name(&self) -> String {
        "gmr".into()
    }
    fn predict(&self, obs: &[Point; HORIZON]) -> [Point; HORIZON] {
        GmrModel::predict(self, obs)
    }
}
