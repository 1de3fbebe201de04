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

use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io};
use crate::core::msg::{Prediction, Window, now_ns};
use crate::predict::gmr::model::GmrModel;
use crate::stages::prediction::{check_dt, prediction_model, refuse, window_dt};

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

impl Spec for GmrConfig {
    fn accepts(&self, t: &Topic) -> bool {
        *t == Topic::Window
    }

    fn emits(&self, t: &Topic) -> bool {
        matches!(t, Topic::Prediction { .. })
    }

    fn samples(&self) -> Option<usize> {
        Some(self.samples)
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for GmrConfig {
    const TYPE: &'static str = "gmr";
    const ROLE: Role = Role::Stage;
}

impl GmrConfig {
    pub fn build(&self, cx: &BuildCx) -> Result<GmrStage, BuildError> {
        let model_name = prediction_model(cx)?;
        let path = cx.resolve(&self.model);
        let model = GmrModel::load(&path)?;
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
            let Some(w) = io.decode::<Window>(m.payload) else {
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
    use std::path::Path;

    use super::*;
    use crate::bus::Topic;
    use crate::component::UpstreamDt;
    use crate::component::harness::{self, drive};
    use crate::core::msg::{AnyMessage, HORIZON};
    use crate::stages::prediction::refuse;

    fn window(seq: u64, dt: f64) -> Window {
        Window {
            site: "t".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            dt,
            max_gap: 0.5,
            points: std::array::from_fn(|k| [0.3 - 0.01 * k as f64, -0.1, 1.2 - 0.05 * k as f64]),
            t_last_ns: seq as i64,
            seq,
            track: 0,
            created_ns: 0,
        }
    }

    fn config() -> GmrConfig {
        toml::from_str(r#"model = "models/gmr-demo/gmr.json""#).expect("config")
    }

    fn model_cx<'a>(out: &'a Topic, dt: f64) -> BuildCx<'a> {
        harness::cx(
            Path::new(env!("CARGO_MANIFEST_DIR")),
            "gmr",
            &[Topic::Window],
            Some(out),
            UpstreamDt::Known(dt),
        )
    }

    /// Over the in-memory bus: the shipped demo model's conditional mean and covariances for
    /// each window it can answer; a window of another dt is counted, not answered.
    #[test]
    fn answers_with_the_models_mean_and_covariance() {
        let out = Topic::Prediction {
            model: "gmr".into(),
        };
        let stage = config().build(&model_cx(&out, 0.1)).expect("build");
        let model =
            GmrModel::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models/gmr-demo/gmr.json"))
                .expect("model");
        let msgs = [window(0, 0.1), window(1, 0.2), window(2, 0.1)]
            .into_iter()
            .map(|w| ("v".to_string(), AnyMessage::Window(w)))
            .collect();
        let d = drive(
            Box::new(stage),
            "t",
            &[(Topic::Window, msgs)],
            Some(&out),
            1,
        )
        .unwrap();
        d.assert_ran();
        let preds = d.messages::<Prediction>();
        assert_eq!(
            preds.iter().map(|p| p.window_seq).collect::<Vec<_>>(),
            [0, 2]
        );
        for p in &preds {
            assert_eq!(p.points, model.predict(&window(p.window_seq, 0.1).points));
            assert_eq!(p.cov.as_ref().map(Vec::len), Some(HORIZON));
            assert_eq!(p.model_version, model.file.version);
        }
        assert_eq!(d.counters.dropped.get("dt_mismatch"), Some(&1));
    }

    /// A model of another dt than the window stage's is refused at build, as one typed error.
    #[test]
    fn a_model_of_another_dt_is_refused_at_build() {
        let out = Topic::Prediction {
            model: "gmr".into(),
        };
        match config().build(&model_cx(&out, 0.2)) {
            Err(BuildError::DtMismatch {
                model_dt, stage_dt, ..
            }) => assert_eq!((model_dt, stage_dt), (0.1, 0.2)),
            Err(e) => panic!("expected DtMismatch, got {e}"),
            Ok(_) => panic!("a dt mismatch was accepted"),
        }
    }

    #[test]
    fn windows_a_model_cannot_answer_are_refused_with_a_reason() {
        let mut w = window(3, 0.1);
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
