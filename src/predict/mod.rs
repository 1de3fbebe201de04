//! Every model's math, free of the bus: constant velocity, GMR, the GAN through ONNX Runtime,
//! the simulated sets' own process (and its floor), the simulator's physics, and the window
//! stage's pure core. Stages, `touchdown eval` and `touchdown fit` all use these.

pub mod cv;
pub mod gan;
pub mod gmr;
pub mod onnx;
pub mod precision;
pub mod process;
pub mod simulator;
pub mod spread;
pub mod surprise_table;
pub mod windower;

use crate::core::msg::{HORIZON, Point};

/// A model that predicts the next 10 points from the observed 10 alone.
pub trait Predictor {
    fn name(&self) -> String;
    fn predict(&self, obs: &[Point; HORIZON]) -> [Point; HORIZON];
}
