//! Stages: components that turn one input topic into one output topic.
//!
//! One file per stage `type`; this registry maps the name to its config and builder.

pub mod accuracy;
pub mod cv;
pub mod error;
pub mod gan;
pub mod gmr;
pub mod prediction;
pub mod score;
pub mod surprise;
pub mod window;

use crate::bus::Topic;
use crate::component::{BuildCx, BuildError, Component};

#[derive(Debug, Clone)]
pub enum StageConfig {
    Window(window::WindowConfig),
    Cv(cv::CvConfig),
    Gmr(gmr::GmrConfig),
    Gan(gan::GanConfig),
    Score(score::ScoreConfig),
    Error(error::ErrorConfig),
    Accuracy(accuracy::AccuracyConfig),
    Surprise(surprise::SurpriseConfig),
}

impl StageConfig {
    pub const TYPES: &'static [&'static str] = &[
        "window", "cv", "gmr", "gan", "score", "error", "accuracy", "surprise",
    ];

    pub fn parse(type_name: &str, t: toml::Table) -> Result<Self, String> {
        let v = toml::Value::Table(t);
        let e = |e: toml::de::Error| e.message().to_string();
        match type_name {
            "window" => v.try_into().map(Self::Window).map_err(e),
            "cv" => v.try_into().map(Self::Cv).map_err(e),
            "gmr" => v.try_into().map(Self::Gmr).map_err(e),
            "gan" => v.try_into().map(Self::Gan).map_err(e),
            "score" => v.try_into().map(Self::Score).map_err(e),
            "error" => v.try_into().map(Self::Error).map_err(e),
            "accuracy" => v.try_into().map(Self::Accuracy).map_err(e),
            "surprise" => v.try_into().map(Self::Surprise).map_err(e),
            other => Err(format!(
                "unknown stage type {other:?} (known: {:?})",
                Self::TYPES
            )),
        }
    }

    pub fn problems(&self) -> Vec<String> {
        match self {
            Self::Window(c) => c.problems(),
            Self::Cv(c) => c.problems(),
            Self::Gmr(c) => c.problems(),
            Self::Gan(c) => c.problems(),
            Self::Score(c) => c.problems(),
            Self::Error(c) => c.problems(),
            Self::Accuracy(c) => c.problems(),
            Self::Surprise(c) => c.problems(),
        }
    }

    /// Does this stage join several inputs (`inputs = [...]`)?
    pub fn joins(&self) -> bool {
        matches!(
            self,
            Self::Score(_) | Self::Error(_) | Self::Accuracy(_) | Self::Surprise(_)
        )
    }

    /// Samples each prediction of this stage carries (predictors that draw them).
    pub fn samples(&self) -> Option<usize> {
        match self {
            Self::Gan(c) => Some(c.samples),
            Self::Gmr(c) => Some(c.samples),
            _ => None,
        }
    }

    /// The step of the windows this stage emits (a window stage's dt).
    pub fn output_dt(&self) -> Option<f64> {
        match self {
            Self::Window(c) => Some(c.dt),
            _ => None,
        }
    }

    /// Can this stage take `t` as input?
    pub fn accepts(&self, t: &Topic) -> bool {
        match self {
            Self::Window(_) => *t == Topic::Position,
            Self::Cv(_) | Self::Gmr(_) | Self::Gan(_) => *t == Topic::Window,
            Self::Score(_) => matches!(t, Topic::Window | Topic::Prediction { .. }),
            Self::Error(_) => {
                matches!(
                    t,
                    Topic::Position | Topic::Window | Topic::Prediction { .. }
                )
            }
            Self::Accuracy(_) => matches!(t, Topic::Error { .. }),
            Self::Surprise(_) => matches!(t, Topic::Window | Topic::Prediction { .. }),
        }
    }

    /// Can this stage produce `t`?
    pub fn emits(&self, t: &Topic) -> bool {
        match self {
            Self::Window(_) => *t == Topic::Window,
            Self::Cv(_) | Self::Gmr(_) | Self::Gan(_) => matches!(t, Topic::Prediction { .. }),
            Self::Score(_) => *t == Topic::Score,
            Self::Error(_) => matches!(t, Topic::Error { .. }),
            Self::Accuracy(_) => *t == Topic::Accuracy,
            Self::Surprise(_) => *t == Topic::Alert,
        }
    }

    pub fn build(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(match self {
            Self::Window(c) => Box::new(c.build(cx)?),
            Self::Cv(c) => Box::new(c.build(cx)?),
            Self::Gmr(c) => Box::new(c.build(cx)?),
            Self::Gan(c) => Box::new(c.build(cx)?),
            Self::Score(c) => Box::new(c.build(cx)?),
            Self::Error(c) => Box::new(c.build(cx)?),
            Self::Accuracy(c) => Box::new(c.build(cx)?),
            Self::Surprise(c) => Box::new(c.build(cx)?),
        })
    }
}
