//! Source `simulate`: unlimited landing traffic of the paper's simulated kinds.
//!
//! Follows the generating process of the paper's MATLAB scripts (see `../shared/data/README.md`):
//! each flight is 20 ticks; at tick t (1..20) velocity = (goal - pos) / (21 - t) + U(-7.5, 7.5)
//! per axis, the horizontal velocity clipped one-sided at 22 toward the goal per axis, descent
//! at -9, and z kept >= 0; the position after each tick is published. `linear` starts at
//! (±400 ± U(-100,100), ±400 ± U(-100,100), 140 ± U(-7.5,7.5)) and flies to (0,0,0);
//! `vertical` starts at (±200 ± U(-50,50), ±200 ± U(-50,50), 75 ± U(-3.5,3.5)), flies ticks 1-9
//! toward (0,0,z_start) with (goal - pos)/(11 - t), then ticks 10-20 to (0,0,0). Flight i starts in
//! quadrant i mod 4. `vehicles` flights are in the air at once, their starts staggered; one tick
//! is `tick` seconds of vehicle time. Seeded: the same seed gives the same traffic. Ends after
//! `count` flights (never, if unset) or on stop.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use std::time::{Duration, Instant};

use crate::component::{BuildError, Component, ComponentError};
use crate::msg::{Point, Position, now_ns};
use crate::pipeline::BuildCx;
use crate::resample::secs_to_ns;
use crate::runtime::Io;

/// Ticks per simulated flight.
pub const TICKS: u32 = 20;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    Vertical,
    Linear,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulateConfig {
    /// `vertical` or `linear`.
    pub kind: Kind,
    /// Flights in the air at once.
    #[serde(default = "default_vehicles")]
    pub vehicles: u32,
    /// Total flights, then the source ends; unset = unlimited.
    #[serde(default)]
    pub count: Option<u64>,
    /// Ticks per wall-clock second; 0 = as fast as the pipeline accepts.
    #[serde(default = "default_rate")]
    pub rate: f64,
    /// Vehicle-time seconds per tick.
    #[serde(default = "default_tick")]
    pub tick: f64,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "super::replay::default_frame")]
    pub frame: String,
}

fn default_vehicles() -> u32 {
    4
}
fn default_rate() -> f64 {
    1.0
}
fn default_tick() -> f64 {
    1.0
}

impl SimulateConfig {
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.vehicles == 0 {
            out.push("vehicles must be >= 1".into());
        }
        if !(self.rate >= 0.0 && self.rate.is_finite()) {
            out.push(format!("rate = {} must be >= 0", self.rate));
        }
        if !(self.tick > 0.0 && self.tick.is_finite()) {
            out.push(format!("tick = {} must be > 0", self.tick));
        }
        out
    }

    pub fn build(&self, _cx: &BuildCx) -> Result<Simulate, BuildError> {
        Ok(Simulate { cfg: self.clone() })
    }
}

/// One simulated flight in progress.
#[derive(Debug, Clone)]
pub struct Flight {
    pub number: u64,
    kind: Kind,
    pos: Point,
    z_start: f64,
    /// Sign of the start quadrant per horizontal axis.
    sign: [f64; 2],
    /// Ticks done so far.
    pub ticks: u32,
}

impl Flight {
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
        Flight {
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
        Flight {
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
pub fn windows(kind: Kind, count: u64, seed: u64) -> Vec<crate::data::Trajectory> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|i| {
            let mut f = Flight::start(kind, i, &mut rng);
            std::array::from_fn(|_| f.step(&mut rng))
        })
        .collect()
}

pub struct Simulate {
    cfg: SimulateConfig,
}

impl Component for Simulate {
    fn run(self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        let cfg = &self.cfg;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let kind_name = match cfg.kind {
            Kind::Vertical => "vertical",
            Kind::Linear => "linear",
        };
        let n = cfg.vehicles as u64;
        // Slot j's first flight starts at tick j * 20 / n, so landings are spread out.
        let mut slots: Vec<Option<Flight>> = vec![None; cfg.vehicles as usize];
        let mut next_number = 0u64;
        let site = io.site().to_string();
        let source = io.id().to_string();
        let start = Instant::now();
        let mut tick: u64 = 0;
        loop {
            if cfg.rate > 0.0 {
                let due = start + Duration::from_secs_f64(tick as f64 / cfg.rate);
                if !io.sleep_until(due) {
                    break;
                }
            } else if io.stop_requested() {
                break;
            }
            let mut any = false;
            for (j, slot) in slots.iter_mut().enumerate() {
                if slot.as_ref().is_none_or(Flight::done) {
                    let may_start = tick >= (j as u64) * u64::from(TICKS) / n;
                    let left = cfg.count.is_none_or(|c| next_number < c);
                    *slot = if may_start && left {
                        next_number += 1;
                        Some(Flight::start(cfg.kind, next_number - 1, &mut rng))
                    } else {
                        None
                    };
                }
                let Some(f) = slot.as_mut() else { continue };
                any = true;
                let p = f.step(&mut rng);
                let vehicle = format!("sim-{kind_name}-{}", f.number);
                let pos = Position {
                    site: site.clone(),
                    vehicle: vehicle.clone(),
                    source: source.clone(),
                    frame: cfg.frame.clone(),
                    t_ns: secs_to_ns((tick + 1) as f64 * cfg.tick),
                    recv_ns: now_ns(),
                    seq: u64::from(f.ticks - 1),
                    x: p[0],
                    y: p[1],
                    z: p[2],
                };
                io.publish(&vehicle, &pos)?;
            }
            let finished = cfg.count.is_some_and(|c| next_number >= c);
            if !any && finished {
                break;
            }
            tick += 1;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Replays the process on the paper's files: every transition must be explained by
    /// per-axis noise in [-7.5, 7.5] after the documented velocity rule.
    fn check_file(kind: Kind, path: &str) {
        let Ok(trajs) = crate::data::read_windows(std::path::Path::new(path)) else {
            panic!("cannot read {path}; tests need ../shared/data");
        };
        let mut worst: f64 = 0.0;
        for (i, tr) in trajs.iter().enumerate().take(300) {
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
                    }
                }
                let _ = i;
            }
        }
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
                let mut f = Flight::start(kind, i, &mut rng);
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
