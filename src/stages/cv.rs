//! Stage `cv`: constant-velocity prediction, the honest baseline.
//!
//! The velocity is the mean displacement per step over the last `history` steps of the window;
//! point k (1..10) is `last + k * velocity`. Publishes on `prediction/<model>`, the model name
//! being the output topic's last chunk. End of input: ends after the last window.

use nalgebra::Vector3;
use serde::Deserialize;

use crate::component::{BuildError, Component, ComponentError};
use crate::msg::{HORIZON, Point, Prediction, Window, now_ns};
use crate::pipeline::BuildCx;
use crate::runtime::Io;

pub const VERSION: &str = "cv-1";

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CvConfig {
    /// Steps of the window the velocity is averaged over (1..=9).
    #[serde(default = "default_history")]
    pub history: usize,
}

fn default_history() -> usize {
    1
}

impl Default for CvConfig {
    fn default() -> Self {
        Self {
            history: default_history(),
        }
    }
}

impl CvConfig {
    pub fn problems(&self) -> Vec<String> {
        if (1..HORIZON).contains(&self.history) {
            Vec::new()
        } else {
            vec![format!("history = {} must be in 1..=9", self.history)]
        }
    }

    pub fn build(&self, cx: &BuildCx) -> Result<CvStage, BuildError> {
        let model = crate::stages::predictor::prediction_model(cx)?;
        Ok(CvStage {
            cfg: self.clone(),
            model,
        })
    }
}

/// Predicts the next [`HORIZON`] points from `obs` (oldest first).
pub fn predict(obs: &[Point; HORIZON], history: usize) -> [Point; HORIZON] {
    let last = Vector3::from(obs[HORIZON - 1]);
    let first = Vector3::from(obs[HORIZON - 1 - history]);
    let v = (last - first) / history as f64;
    std::array::from_fn(|k| (last + v * (k + 1) as f64).into())
}

pub struct CvStage {
    cfg: CvConfig,
    model: String,
}

impl Component for CvStage {
    fn run(self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        while let Some(m) = io.recv() {
            let Some(w) = io.decode::<Window>(&m.payload) else {
                continue;
            };
            if !w.points.iter().flatten().all(|v| v.is_finite()) {
                io.drop_msg("non_finite", format!("window {} of {}", w.seq, w.vehicle));
                continue;
            }
            let p = Prediction {
                site: w.site.clone(),
                vehicle: w.vehicle.clone(),
                frame: w.frame.clone(),
                model: self.model.clone(),
                model_version: VERSION.to_string(),
                window_seq: w.seq,
                t_last_ns: w.t_last_ns,
                dt: w.dt,
                points: predict(&w.points, self.cfg.history),
                samples: None,
                cov: None,
                window_created_ns: w.created_ns,
                predicted_ns: now_ns(),
            };
            io.publish(&w.vehicle, &p)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extrapolates_the_last_velocity() {
        let obs: [Point; HORIZON] =
            std::array::from_fn(|i| [i as f64, 0.5 * (i * i) as f64, -(i as f64)]);
        let p = predict(&obs, 1);
        // Last displacement is (1, 40.5 - 32 = 8.5, -1).
        assert_eq!(p[0], [10.0, 49.0, -10.0]);
        assert_eq!(p[9], [19.0, 40.5 + 85.0, -19.0]);
        let p3 = predict(&obs, 3);
        // Mean over the last 3 steps: ((9-6), (40.5-18)/3 = 7.5, -1).
        assert_eq!(p3[0], [10.0, 48.0, -10.0]);
    }
}
