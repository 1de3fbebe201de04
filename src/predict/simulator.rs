//! The simulator's physics: the generating process of the paper's simulated sets, used alike
//! by the `simulate` source, `touchdown eval` (the process and its floor) and `flights simulate`.
//!
//! It follows the generating process of the paper's MATLAB scripts (see `../shared/data/README.md`):
//! each flight is 20 ticks; at tick t (1..20) velocity = (goal - pos) / (21 - t) + U(-7.5, 7.5)
//! per axis, the horizontal velocity clipped one-sided at 22 toward the goal per axis, descent
//! at -9, and z kept >= 0; the position after each tick is published. `linear` starts at
//! (±400 ± U(-100,100), ±400 ± U(-100,100), 140 ± U(-7.5,7.5)) and flies to (0,0,0);
//! `vertical` starts at (±200 ± U(-50,50), ±200 ± U(-50,50), 75 ± U(-3.5,3.5)), flies ticks 1-9
//! toward (0,0,z_start) with (goal - pos)/(11 - t), then ticks 10-20 to (0,0,0). Flight i starts in
//! quadrant i mod 4.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

use crate::core::msg::Point;
use crate::core::trajectory::Trajectory;

/// Ticks per simulated flight.
pub const TICKS: u32 = 20;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    Vertical,
    Linear,
}

/// One simulated flight in progress.
#[derive(Debug, Clone)]
pub struct SimFlight {
    pub number: u64,
    kind: Kind,
    pos: Point,
    z_start: f64,
    /// Sign of the start quadrant per horizontal axis.
    sign: [f64; 2],
    /// Ticks done so far.
    pub ticks: u32,
}

impl SimFlight {
    /// A new flight number `i`, its start drawn from `rng`.
    pub fn start(kind: Kind, i: u64, rng: &mut impl Rng) -> Self {
        // Quadrant order of the paper's files: i mod 4 = 0 (-,+), 1 (+,-), 2 (-,-), 3 (+,+).
        let sign = match i % 4 {
            0 => [-1.0, 1.0],
            1 => [1.0, -1.0],
            2 => [-1.0, -1.0],
            _ => [1.0, 1.0],
        };
        let (r, n, z0, nz) = match kind {
            Kind::Linear => (400.0, 100.0, 140.0, 7.5),
            Kind::Vertical => (200.0, 50.0, 75.0, 3.5),
        };
        let pos = [
            sign[0] * r + rng.random_range(-n..=n),
            sign[1] * r + rng.random_range(-n..=n),
            z0 + rng.random_range(-nz..=nz),
        ];
        SimFlight {
            number: i,
            kind,
            pos,
            z_start: pos[2],
            sign,
            ticks: 0,
        }
    }

    /// A flight seen at step `step` of its window (after tick `step + 1`) at `pos`, its start
    /// quadrant from the signs of its first point: the process has no other state after tick 9,
    /// so this continues it exactly (earlier, vertical would need the start height).
    pub fn resume(kind: Kind, first: Point, pos: Point, step: u32) -> Self {
        let sign = [first[0].signum(), first[1].signum()];
        SimFlight {
            number: 0,
            kind,
            pos,
            z_start: first[2],
            sign,
            ticks: step + 1,
        }
    }

    /// Advances one tick and returns the new position.
    pub fn step(&mut self, rng: &mut impl Rng) -> Point {
        // Noise drawn per axis in x, y, z order (the seed fixes the traffic).
        let u: Point = std::array::from_fn(|_| rng.random_range(-7.5..=7.5));
        self.step_with(u)
    }

    /// Advances one tick with the given per-axis velocity noise (each in [-7.5, 7.5]).
    pub fn step_with(&mut self, u: Point) -> Point {
        self.ticks += 1;
        let t = f64::from(self.ticks);
        let (goal, denom) = match self.kind {
            Kind::Vertical if self.ticks <= 9 => ([0.0, 0.0, self.z_start], 11.0 - t),
            _ => ([0.0, 0.0, 0.0], 21.0 - t),
        };
        let mut v: Point = std::array::from_fn(|k| (goal[k] - self.pos[k]) / denom + u[k]);
        for (vk, sign) in v.iter_mut().zip(self.sign) {
            // One-sided clip toward the goal, the side fixed by the start quadrant.
            *vk = if sign > 0.0 {
                vk.max(-22.0)
            } else {
                vk.min(22.0)
            };
        }
        v[2] = v[2].max(-9.0);
        for (p, vk) in self.pos.iter_mut().zip(v) {
            *p += vk;
        }
        self.pos[2] = self.pos[2].max(0.0);
        self.pos
    }

    pub fn done(&self) -> bool {
        self.ticks >= TICKS
    }
}

/// `count` whole flights of the process as 20-point windows (window step s is the position after
/// tick s + 1, as in the paper's files): fresh test sets of any size, drawn like the val sets.
pub fn windows(kind: Kind, count: u64, seed: u64) -> Vec<Trajectory> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|i| {
            let mut f = SimFlight::start(kind, i, &mut rng);
            std::array::from_fn(|_| f.step(&mut rng))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Replays the process on the paper's files: every transition must be explained by
    /// per-axis noise in [-7.5, 7.5] after the documented velocity rule.
    fn check_file(kind: Kind, path: &str) {
        let Ok(trajs) = crate::formats::window_file::read_windows(std::path::Path::new(path))
        else {
            panic!("cannot read {path}; tests need ../shared/data");
        };
        // The paper's val files have 300 windows: an empty or short file must fail, not pass.
        assert_eq!(trajs.len(), 300, "{path}: expected the 300 val windows");
        let mut worst: f64 = 0.0;
        let mut checked = 0usize;
        for tr in &trajs {
            for s in 1..20 {
                let t = (s + 1) as f64; // window step s is the position after tick s + 1
                let (goal, denom) = match kind {
                    Kind::Vertical if s < 9 => ([0.0, 0.0, f64::NAN], 11.0 - t),
                    _ => ([0.0, 0.0, 0.0], 21.0 - t),
                };
                // Only x and y unclipped transitions can be checked without the start z.
                for k in 0..2 {
                    let v = tr[s][k] - tr[s - 1][k];
                    let pull = (goal[k] - tr[s - 1][k]) / denom;
                    let clipped = (v.abs() - 22.0).abs() < 1e-3;
                    if !clipped {
                        worst = worst.max((v - pull).abs());
                        checked += 1;
                    }
                }
            }
        }
        // Most transitions are unclipped: 300 windows x 19 steps x 2 axes = 11,400 at most.
        assert!(
            checked > 5_000,
            "{path}: only {checked} transitions checked"
        );
        assert!(
            worst <= 7.5 + 1e-3,
            "{path}: a transition needs noise {worst}"
        );
    }

    #[test]
    fn the_rule_explains_the_papers_files() {
        check_file(Kind::Linear, "../shared/data/linear/val.csv");
        check_file(Kind::Vertical, "../shared/data/vertical/val.csv");
    }

    #[test]
    fn simulated_flights_land_and_stay_in_their_quadrant() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for kind in [Kind::Linear, Kind::Vertical] {
            for i in 0..40 {
                let mut f = SimFlight::start(kind, i, &mut rng);
                let first = f.step(&mut rng);
                let mut last = first;
                while !f.done() {
                    last = f.step(&mut rng);
                    assert!(last[2] >= 0.0);
                }
                assert_eq!(f.ticks, TICKS);
                // The last tick aims at the goal; the speed clip (22 a tick) can leave linear
                // flights, which start up to 500 away, short of it.
                assert!(last[0].abs() < 100.0 && last[1].abs() < 100.0, "{last:?}");
                assert!(first[0].signum() == f.sign[0] && first[1].signum() == f.sign[1]);
            }
        }
    }
}
