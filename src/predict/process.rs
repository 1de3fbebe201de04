//! The simulated sets' generating process as a sampler: Monte Carlo rollouts of the paper's
//! MATLAB process (`predict::simulator`) from a window's step 9.
//!
//! Given the observed 10 points, the future depends only on step 9's position and the start
//! quadrant (`../shared/data/README.md`), so these rollouts are draws from the true conditional
//! distribution. Their mean over many draws is the best point prediction any model can make (the
//! issue's floor), and their coverage is what a perfectly calibrated sampler scores on
//! `touchdown eval`'s spread statistic: the reference the GAN's spread is judged against.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::simulator::{Kind, SimFlight};
use crate::core::msg::{HORIZON, Point};
use crate::core::sampling::{Design, symmetric_rows};
use crate::core::trajectory::{Samples, mean_of};

/// The process of one simulated dataset.
pub struct Process {
    pub kind: Kind,
    pub seed: u64,
    /// How one window's rollouts' noise depends on each other (as the GAN's).
    pub design: Design,
}

impl Process {
    /// The kind a window file's path names (`vertical` or `linear`), if any.
    pub fn for_path(path: &std::path::Path, seed: u64) -> Option<Self> {
        let p = path.to_string_lossy();
        let kind = if p.contains("vertical") {
            Kind::Vertical
        } else if p.contains("linear") {
            Kind::Linear
        } else {
            return None;
        };
        Some(Process {
            kind,
            seed,
            design: Design::default(),
        })
    }

    /// `k` rollouts of window number `index` (its seed), and their mean. Like the GAN's noise
    /// (`predict::gan::window_noise`), the rollouts' U(−7.5, 7.5) velocity noise follows `design`: each
    /// rollout is still a draw of the process.
    pub fn sample(&self, index: u64, obs: &[Point; HORIZON], k: usize) -> Samples {
        let mut rng =
            ChaCha8Rng::seed_from_u64(self.seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        const D: usize = 3 * HORIZON;
        let noise = symmetric_rows(&mut rng, self.design, k, D, |u| 7.5 * u);
        let samples: Vec<[Point; HORIZON]> = noise
            .chunks(D)
            .map(|u| {
                let mut f =
                    SimFlight::resume(self.kind, obs[0], obs[HORIZON - 1], HORIZON as u32 - 1);
                std::array::from_fn(|t| f.step_with([u[3 * t], u[3 * t + 1], u[3 * t + 2]]))
            })
            .collect();
        Samples {
            mean: mean_of(&samples),
            samples,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::trajectory::split;
    use crate::formats::window_file::read_windows;

    /// Every val transition the process can make from step 9 stays within its noise box: the
    /// rollouts start where the window is, so their first point is within 7.5 per axis (plus
    /// the clip) of the true next point's deterministic part. Checked against the data: the
    /// true step 10 lies inside the range of many rollouts' step 10 on every axis.
    #[test]
    fn rollouts_bracket_the_true_next_point() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
        for name in ["vertical", "linear"] {
            let path = root.join(name).join("val.csv");
            let trajs = read_windows(&path).expect("val file");
            let p = Process::for_path(&path, 1).expect("kind from path");
            for (i, t) in trajs.iter().enumerate().take(50) {
                let (obs, fut) = split(t);
                let s = p.sample(i as u64, &obs, 400);
                for axis in 0..3 {
                    let lo = s
                        .samples
                        .iter()
                        .map(|x| x[0][axis])
                        .fold(f64::INFINITY, f64::min);
                    let hi = s
                        .samples
                        .iter()
                        .map(|x| x[0][axis])
                        .fold(f64::NEG_INFINITY, f64::max);
                    let v = fut[0][axis];
                    assert!(
                        v >= lo - 0.5 && v <= hi + 0.5,
                        "{name} window {i} axis {axis}: truth {v} outside rollouts [{lo}, {hi}]"
                    );
                }
            }
        }
    }
}
