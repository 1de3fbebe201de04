//! Constant velocity, the honest baseline: the velocity is the mean displacement per step over
//! the last `history` steps of the window; point k (1..10) is `last + k * velocity`.

use nalgebra::Vector3;

use super::Predictor;
use crate::core::msg::{HORIZON, Point};

/// Predicts the next [`HORIZON`] points from `obs` (oldest first).
pub fn predict(obs: &[Point; HORIZON], history: usize) -> [Point; HORIZON] {
    let last = Vector3::from(obs[HORIZON - 1]);
    let first = Vector3::from(obs[HORIZON - 1 - history]);
    let v = (last - first) / history as f64;
    std::array::from_fn(|k| (last + v * (k + 1) as f64).into())
}

/// Constant velocity over the last `history` steps, as a [`Predictor`].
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
        predict(obs, self.history)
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
