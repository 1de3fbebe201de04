//! Stage `cv`: constant-velocity prediction ([`crate::predict::cv`]), the honest baseline.
//! Publishes on `prediction/<model>`, the model name being the output topic's last chunk. End
//! of input: ends after the last window.

use serde::Deserialize;

use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io};
use crate::core::msg::{HORIZON, Prediction, Window, now_ns};
use crate::predict::cv::predict;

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

impl Spec for CvConfig {
    fn problems(&self) -> Vec<String> {
        if (1..HORIZON).contains(&self.history) {
            Vec::new()
        } else {
            vec![format!("history = {} must be in 1..=9", self.history)]
        }
    }

    fn accepts(&self, t: &Topic) -> bool {
        *t == Topic::Window
    }

    fn emits(&self, t: &Topic) -> bool {
        matches!(t, Topic::Prediction { .. })
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for CvConfig {
    const TYPE: &'static str = "cv";
    const ROLE: Role = Role::Stage;
}

impl CvConfig {
    pub fn build(&self, cx: &BuildCx) -> Result<CvStage, BuildError> {
        let model = crate::stages::prediction::prediction_model(cx)?;
        Ok(CvStage {
            cfg: self.clone(),
            model,
        })
    }
}

pub struct CvStage {
    cfg: CvConfig,
    model: String,
}

impl Component for CvStage {
    fn run(self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        while let Some(m) = io.recv() {
            let Some(w) = io.decode::<Window>(m.payload) else {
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
    use std::path::Path;

    use super::*;
    use crate::bus::Topic;
    use crate::component::UpstreamDt;
    use crate::component::harness::{cx, drive};
    use crate::core::msg::AnyMessage;

    fn window(seq: u64, x0: f64) -> Window {
        Window {
            site: "t".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            dt: 0.1,
            max_gap: 0.5,
            points: std::array::from_fn(|k| [x0 + k as f64, 0.0, 1.0]),
            t_last_ns: seq as i64 * 100_000_000,
            seq,
            track: 0,
            created_ns: 7,
        }
    }

    /// Over the in-memory bus: every window answered in order, under the output's model name,
    /// by the baseline's math; a non-finite window counted, not answered.
    #[test]
    fn answers_each_window_and_counts_the_ones_it_cannot() {
        let out = Topic::Prediction {
            model: "base".into(),
        };
        let cx = cx(
            Path::new("."),
            "cv",
            &[Topic::Window],
            Some(&out),
            UpstreamDt::Known(0.1),
        );
        let stage = CvConfig::default().build(&cx).expect("build");
        let mut bad = window(2, 0.0);
        bad.points[3][0] = f64::NAN;
        let msgs = [window(0, 0.0), window(1, 5.0), bad, window(3, 9.0)]
            .into_iter()
            .map(|w| ("v".to_string(), AnyMessage::Window(w)))
            .collect();
        let d = drive(
            Box::new(stage),
            "t",
            &[(Topic::Window, msgs)],
            Some(&out),
            2,
        )
        .unwrap();
        d.assert_ran();
        let preds = d.messages::<Prediction>();
        assert_eq!(
            preds.iter().map(|p| p.window_seq).collect::<Vec<_>>(),
            [0, 1, 3]
        );
        for p in &preds {
            let w = window(p.window_seq, [0.0, 5.0, 0.0, 9.0][p.window_seq as usize]);
            assert_eq!(p.points, predict(&w.points, 1));
            assert_eq!((p.model.as_str(), p.window_created_ns), ("base", 7));
        }
        assert_eq!(d.counters.received, 4);
        assert_eq!(d.counters.sent, 3);
        assert_eq!(d.counters.dropped.get("non_finite"), Some(&1));
    }

    #[test]
    fn an_output_not_named_prediction_is_refused() {
        let cx = cx(
            Path::new("."),
            "cv",
            &[Topic::Window],
            Some(&Topic::Score),
            UpstreamDt::Known(0.1),
        );
        assert!(matches!(
            CvConfig::default().build(&cx),
            Err(BuildError::OutputNaming { .. })
        ));
    }
}
