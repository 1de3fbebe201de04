//! Stages: components that turn their input topic (or several, joined) into one output topic.
//!
//! One file per stage `type`; each declares its type, config and
//! capabilities there; [`REGISTRY`] lists them.

pub mod accuracy;
pub mod conflict;
pub mod cv;
pub mod error;
pub mod gan;
pub mod gmr;
pub mod prediction;
pub mod score;
pub mod surprise;
pub mod window;

use crate::component::spec::Registration;

/// Every stage type, one line each: its file declares the rest (`impl Spec`, `impl Declare`).
pub const REGISTRY: &[Registration] = &[
    Registration::of::<window::WindowConfig>(),
    Registration::of::<cv::CvConfig>(),
    Registration::of::<gmr::GmrConfig>(),
    Registration::of::<gan::GanConfig>(),
    Registration::of::<score::ScoreConfig>(),
    Registration::of::<error::ErrorConfig>(),
    Registration::of::<accuracy::AccuracyConfig>(),
    Registration::of::<surprise::SurpriseConfig>(),
    Registration::of::<conflict::ConflictConfig>(),
];
