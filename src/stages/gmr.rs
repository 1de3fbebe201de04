//! Stage `gmr`: Gaussian Mixture Regression, the paper's baseline, as a density.
//!
//! Loads a model file (`touchdown fit gmr`) at build and refuses one whose dimensions are wrong
//! or whose dt differs from the window stage feeding it. For every window it publishes the
//! conditional mean as the point prediction, the per-point 3x3 covariance of the conditional
//! mixture, and optionally `samples` draws from it (seeded). Windows with non-finite points or
//! another dt or frame than the model's are dropped and counted. End of input: ends after the
//! last window.

use std::path::PathBuf;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use tracing::info;

use crate::component::{BuildError, Component, ComponentError};
use crate::gmr::model::GmrModel;
use crate::msg::{Prediction, Window, now_ns};
use crate::pipeline::BuildCx;
use crate::runtime::Io;
use crate::stages::predictor::{check_dt, prediction_model, refuse, window_dt};

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GmrConfig {
    /// Model file written by `touchdown fit gmr`; relative to the pipeline file.
    pub model: PathBuf,
    /// Samples of the conditional mixture to publish with each prediction (0 = none).
    #[serde(default)]
    pub samples: usize,
    /// Seed of the sampler.
    #[serde(default)]
    pub seed: u64,
    /// Publish the per-point covariance.
    #[serde(default = "yes")]
    pub covariance: bool,
}

fn yes() -> bool {
    true
}

impl GmrConfig {
    pub fn problems(&self, cx: &crate::pipeline::CheckCx) -> Vec<String> {
        let p = cx.resolve(&self.model);
        if p.is_file() {
            Vec::new()
        } else {
            vec![format!("model {} does not exist", p.display())]
        }
    }

    pub fn build(&self, cx: &BuildCx) -> Result<GmrStage, BuildError> {
        let model_name = prediction_model(cx)?;
        let path = cx.resolve(&self.model);
        let model = GmrModel::load(&path).map_err(|e| BuildError::Invalid(e.to_string()))?;
        check_dt(&path, model.file.dt, window_dt(cx)?)?;
        info!(model = %path.display(), version = %model.file.version, components = model.file.components, "gmr model loaded");
        Ok(GmrStage {
            cfg: self.clone(),
            model,
            model_name,
            rng: ChaCha8Rng::seed_from_u64(self.seed),
        })
    }
}

pub struct GmrStage {
    cfg: GmrConfig,
    model: GmrModel,
    model_name: String,
    rng: ChaCha8Rng,
}

impl GmrStage {
    fn predict(&mut self, w: &Window) -> Prediction {
        let (c, origin) = self.model.condition(&w.points);
        let cov = self
            .cfg
            .covariance
            .then(|| self.model.point_covariances(&c));
        let samples = (self.cfg.samples > 0).then(|| {
            self.model
                .conditioner()
                .sample(&c, self.cfg.samples, &mut self.rng)
                .iter()
                .map(|y| GmrModel::points(y, origin))
                .collect()
        });
        Prediction {
            site: w.site.clone(),
            vehicle: w.vehicle.clone(),
            frame: w.frame.clone(),
            model: self.model_name.clone(),
            model_version: self.model.file.version.clone(),
            window_seq: w.seq,
            t_last_ns: w.t_last_ns,
            dt: w.dt,
            points: GmrModel::points(&c.mean, origin),
            samples,
            cov,
            window_created_ns: w.created_ns,
            predicted_ns: now_ns(),
        }
    }
}

impl Component for GmrStage {
    fn run(mut self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        let dt = self.model.file.dt.unwrap_or(f64::NAN);
        while let Some(m) = io.recv() {
            let Some(w) = io.decode::<Window>(&m.payload) else {
                continue;
            };
            if let Some((reason, detail)) = refuse(&w, dt, &self.model.file.frame) {
                io.drop_msg(reason, detail);
                continue;
            }
            let p = self.predict(&w);
            io.publish(&w.vehicle, &p)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_a_model_cannot_answer_are_refused_with_a_reason() {
        let mut w = Window {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            dt: 0.1,
            max_gap: 0.5,
            points: [[0.0; 3]; crate::msg::HORIZON],
            t_last_ns: 0,
            seq: 3,
            created_ns: 0,
        };
        assert_eq!(refuse(&w, 0.1, "site-enu"), None);
        assert_eq!(
            refuse(&w, 0.2, "site-enu").map(|r| r.0),
            Some("dt_mismatch")
        );
        assert_eq!(refuse(&w, 0.1, "ned").map(|r| r.0), Some("frame_mismatch"));
        w.points[4][1] = f64::NAN;
        assert_eq!(refuse(&w, 0.1, "site-enu").map(|r| r.0), Some("non_finite"));
    }
}
