//! The simulated sets' generating process as a sampler: Monte Carlo rollouts of the paper's
//! MATLAB process (`sources::simulate`) from a window's step 9.
//!
//! Given the observed 10 points, the future depends only on step 9's position and the start
//! quadrant (`../shared/data/README.md`), so these rollouts are draws from the true conditional
//! distribution. Their mean over many draws is the best point prediction any model can make (the
//! issue's floor), and their coverage is what a perfectly calibrated sampler scores on
//! `touchdown eval`'s spread statistic: the reference the GAN's spread is judged against.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::gan::Samples;
use crate::msg::{HORIZON, Point};
use crate::sampling::{Design, symmetric_rows};
use crate::sources::simulate::{Flight, Kind};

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
    /// (`gan::window_noise`), the rollouts' U(−7.5, 7.5) velocity noise follows `design`: each
    /// rollout is still a draw of the process.
    pub fn sample(&self, index: u64, obs: &[Point; HORIZON], k: usize) -> Samples {
        let mut rng =
            ChaCha8Rng::seed_from_u64(self.seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        const D: usize = 3 * HORIZON;
        let noise = symmetric_rows(&mut rng, self.design, k, D, |u| 7.5 * u);
        let samples: Vec<[Point; HORIZON]> = noise
            .chunks(D)
            .map(|u| {
                let mut f = Flight::resume(self.kind, obs[0], obs[HORIZON - 1], HORIZON as u32 - 1);
                std::array::from_fn(|t| f.step_with([u[3 * t], u[3 * t + 1], u[3 * t + 2]]))
            })
            .collect();
        Samples {
            mean: crate::gan::mean_of(&samples),
            samples,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::read_windows;
    use crate::eval::split;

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

    /// The mean of many rollouts is the best point prediction: it reproduces the floor the
    /// issue gives for the val sets (computed independently, by Monte Carlo of the process), and
    /// its spread is calibrated (coverage near 0.90 with many samples).
    #[test]
    fn many_rollouts_reproduce_the_floor_and_a_calibrated_spread() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
        let floors = [
            (
                "vertical",
                [
                    6.66, 8.37, 9.63, 10.44, 10.70, 11.12, 10.87, 9.81, 8.27, 6.37,
                ],
            ),
            (
                "linear",
                [4.87, 6.15, 7.24, 7.85, 8.08, 8.06, 7.92, 7.51, 6.85, 5.59],
            ),
        ];
        for (name, floor) in floors {
            let path = root.join(name).join("val.csv");
            let trajs = read_windows(&path).expect("val file");
            let p = Process::for_path(&path, 3).expect("kind from path");
            let e = crate::eval::evaluate_process(&trajs, &p, 1000);
            for (k, want) in floor.iter().enumerate() {
                let got = e.columns[0].per_point[k].mean;
                assert!(
                    (got - want).abs() <= 0.02 * want,
                    "{name} point {}: mean of 1000 rollouts {got:.3}, floor {want}",
                    k + 1
                );
                let c = e.coverage90[k];
                assert!(
                    (0.84..=0.95).contains(&c),
                    "{name} step {}: coverage {c}",
                    k + 1
                );
            }
        }
    }

    /// `touchdown eval --model floor`: the geometric median of many rollouts is the issue's
    /// floor on the vertical val set (tighter than the mean's 2% above), and at some points a
    /// model fitted to the data does better on these 300 windows than that best prediction, by
    /// chance: the floor is an expectation, each point's error on a finite set a draw.
    #[test]
    fn the_floor_is_the_median_of_rollouts_and_a_draw_on_a_finite_set() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let path = root.join("../shared/data/vertical/val.csv");
        let trajs = read_windows(&path).expect("val file");
        let p = Process::for_path(&path, 0).expect("kind from path");
        let floor = crate::eval::evaluate_floor(&trajs, &p, 1000);
        assert_eq!(floor.model, "floor (median of 1000)");
        let want = [
            6.66, 8.37, 9.63, 10.44, 10.70, 11.12, 10.87, 9.81, 8.27, 6.37,
        ];
        for (k, w) in want.iter().enumerate() {
            let got = floor.per_point[k].mean;
            assert!(
                (got - w).abs() <= 0.01 * w,
                "point {}: floor {got:.3}, issue's {w}",
                k + 1
            );
        }
        let gmr = crate::gmr::model::GmrModel::load(&root.join("models/gmr-vertical/gmr.json"))
            .expect("shipped GMR");
        let g = crate::eval::evaluate(&trajs, &gmr);
        let beaten: Vec<usize> = (0..HORIZON)
            .filter(|&k| g.per_point[k].mean < floor.per_point[k].mean)
            .map(|k| k + 1)
            .collect();
        assert!(!beaten.is_empty(), "GMR beats the floor at no point");
        assert!(
            g.ade.mean > floor.ade.mean,
            "GMR's ADE {} below the floor's {}",
            g.ade.mean,
            floor.ade.mean
        );
    }

    /// Fresh simulated windows written and read back are the same flights, and the stratified
    /// design's mean of 20 rollouts is nearer the truth than plain antithetic pairs' on them:
    /// the gain `touchdown eval --noise` shows, resolved by 4,000 windows.
    #[test]
    fn stratified_rollouts_settle_faster_than_antithetic_pairs() {
        let trajs = crate::sources::simulate::windows(Kind::Vertical, 4000, 5);
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("vertical-fresh.csv");
        crate::data::write_windows(&path, &trajs).expect("write");
        assert_eq!(read_windows(&path).expect("read back"), trajs);
        let ade = |design: Design| {
            let p = Process {
                kind: Kind::Vertical,
                seed: 9,
                design,
            };
            crate::eval::evaluate_process(&trajs, &p, 20).columns[0]
                .ade
                .mean
        };
        let (plain, lhs) = (ade(Design::Antithetic), ade(Design::Lhs));
        assert!(lhs < plain, "lhs {lhs:.4} vs antithetic {plain:.4}");
    }
}
