//! `touchdown eval`: per-point displacement error of models on the paper's window files.
//!
//! For each trajectory (steps 0..9 observed, 10..19 the truth), a model predicts 10 points
//! from the observed 10; each table cell is mean ± sample std over trajectories of the error of
//! point k, as in the paper's Table 1.

use std::path::Path;

use crate::data::{DataError, Trajectory, read_windows};
use crate::msg::{HORIZON, Point};
use crate::report::render::Table;
use crate::stats::{MeanStd, dist};

/// A model that predicts from observed points alone.
pub trait Predictor {
    fn name(&self) -> String;
    fn predict(&self, obs: &[Point; HORIZON]) -> [Point; HORIZON];
}

/// Constant velocity over the last `history` steps.
pub struct Cv {
    pub history: usize,
}

impl Predictor for Cv {
    fn name(&self) -> String {
        if self.history == 1 {
            "cv".into()
        } else {
            format!("cv(h={})", self.history)
        }
    }
    fn predict(&self, obs: &[Point; HORIZON]) -> [Point; HORIZON] {
        crate::stages::cv::predict(obs, self.history)
    }
}

/// Errors of one model on one file.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ModelEval {
    pub model: String,
    pub per_point: Vec<MeanStd>,
    pub ade: MeanStd,
    pub fde: MeanStd,
}

/// Splits a trajectory into its observed and future halves.
pub fn split(t: &Trajectory) -> ([Point; HORIZON], [Point; HORIZON]) {
    (
        std::array::from_fn(|k| t[k]),
        std::array::from_fn(|k| t[HORIZON + k]),
    )
}

pub fn evaluate(trajs: &[Trajectory], model: &dyn Predictor) -> ModelEval {
    let mut errors: Vec<Vec<f64>> = (0..HORIZON)
        .map(|_| Vec::with_capacity(trajs.len()))
        .collect();
    let mut ade = Vec::with_capacity(trajs.len());
    for t in trajs {
        let (obs, fut) = split(t);
        let pred = model.predict(&obs);
        let e: Vec<f64> = (0..HORIZON).map(|k| dist(&pred[k], &fut[k])).collect();
        ade.push(e.iter().sum::<f64>() / HORIZON as f64);
        for (k, v) in e.into_iter().enumerate() {
            errors[k].push(v);
        }
    }
    let per_point: Vec<MeanStd> = errors.iter().map(|e| MeanStd::of(e)).collect();
    ModelEval {
        model: model.name(),
        fde: per_point[HORIZON - 1],
        per_point,
        ade: MeanStd::of(&ade),
    }
}

/// Evaluates every model on the file at `path`.
pub fn evaluate_file(
    path: &Path,
    models: &[Box<dyn Predictor>],
) -> Result<(usize, Vec<ModelEval>), DataError> {
    let trajs = read_windows(path)?;
    Ok((
        trajs.len(),
        models
            .iter()
            .map(|m| evaluate(&trajs, m.as_ref()))
            .collect(),
    ))
}

/// The markdown table of an evaluation.
pub fn markdown(path: &Path, n: usize, evals: &[ModelEval]) -> String {
    let t = Table {
        columns: evals
            .iter()
            .map(|e| (e.model.clone(), e.per_point.as_slice()))
            .collect(),
        extra: vec![
            ("ADE", evals.iter().map(|e| e.ade).collect()),
            ("FDE", evals.iter().map(|e| e.fde).collect()),
        ],
    };
    format!(
        "# touchdown eval: {} ({n} trajectories)\n\nPer-point displacement error, mean ± sample std:\n\n{}",
        path.display(),
        t.markdown(2)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cv_is_exact_on_straight_lines() {
        let t: Trajectory = std::array::from_fn(|i| [i as f64, 2.0 * i as f64, 100.0 - i as f64]);
        let e = evaluate(&[t, t], &Cv { history: 1 });
        assert!(e.per_point.iter().all(|m| m.mean.abs() < 1e-12));
        assert_eq!(e.ade.n, 2);
    }
}
