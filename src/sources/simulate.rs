//! Source `simulate`: unlimited landing traffic of the paper's simulated kinds, by the
//! simulator's physics ([`crate::predict::simulator`]).
//!
//! `vehicles` flights are in the air at once, their starts staggered; one tick is `tick` seconds
//! of vehicle time. Seeded: the same seed gives the same traffic. Ends after `count` flights
//! (never, if unset) or on stop.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use std::time::{Duration, Instant};

use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io};
use crate::core::msg::{Position, now_ns};
use crate::core::resample::secs_to_ns;
use crate::predict::simulator::{Kind, SimFlight, TICKS};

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

impl Spec for SimulateConfig {
    fn problems(&self) -> Vec<String> {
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

    fn emits(&self, t: &Topic) -> bool {
        *t == Topic::Position
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for SimulateConfig {
    const TYPE: &'static str = "simulate";
    const ROLE: Role = Role::Source;
}

impl SimulateConfig {
    pub fn build(&self, _cx: &BuildCx) -> Result<Simulate, BuildError> {
        Ok(Simulate { cfg: self.clone() })
    }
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
        let mut slots: Vec<Option<SimFlight>> = vec![None; cfg.vehicles as usize];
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
                if slot.as_ref().is_none_or(SimFlight::done) {
                    let may_start = tick >= (j as u64) * u64::from(TICKS) / n;
                    let left = cfg.count.is_none_or(|c| next_number < c);
                    *slot = if may_start && left {
                        next_number += 1;
                        Some(SimFlight::start(cfg.kind, next_number - 1, &mut rng))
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
                    track: 0,
                    // The flight has landed: its vehicle is forgotten by the window stage (every
                    // flight is a new vehicle id, and an unlimited run must not fill its table).
                    end_of_track: f.done(),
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
    use std::collections::BTreeMap;
    use std::path::Path;

    use super::*;
    use crate::bus::Topic;
    use crate::component::UpstreamDt;
    use crate::component::harness::{cx, drive};

    fn run(seed: u64) -> Vec<Position> {
        let cfg: SimulateConfig = toml::from_str(&format!(
            "kind = \"vertical\"\nvehicles = 2\ncount = 3\nrate = 0\nseed = {seed}"
        ))
        .unwrap();
        let cx = cx(
            Path::new("."),
            "simulate",
            &[],
            Some(&Topic::Position),
            UpstreamDt::None,
        );
        let src = cfg.build(&cx).expect("build");
        let d = drive(Box::new(src), "t", &[], Some(&Topic::Position), 1).unwrap();
        d.assert_ran();
        d.messages::<Position>()
    }

    /// Over the in-memory bus: `count` whole flights of 20 ticks, each vehicle's positions in
    /// tick order one tick apart, landing at the pad (the last fix marked `end_of_track`); the
    /// same seed gives the same traffic.
    #[test]
    fn flies_count_whole_flights_seeded() {
        let got = run(4);
        let mut by_vehicle: BTreeMap<String, Vec<&Position>> = BTreeMap::new();
        for p in &got {
            by_vehicle.entry(p.vehicle.clone()).or_default().push(p);
        }
        assert_eq!(
            by_vehicle.keys().collect::<Vec<_>>(),
            ["sim-vertical-0", "sim-vertical-1", "sim-vertical-2"]
        );
        for ps in by_vehicle.values() {
            assert_eq!(ps.len(), TICKS as usize);
            for (i, p) in ps.iter().enumerate() {
                assert_eq!(p.seq, i as u64);
                // Only the landing fix ends the track (the window stage forgets the vehicle).
                assert_eq!(p.end_of_track, i + 1 == TICKS as usize, "fix {i}");
                if i > 0 {
                    assert_eq!(p.t_ns - ps[i - 1].t_ns, 1_000_000_000);
                }
            }
            let last = ps[ps.len() - 1];
            assert!(last.x.abs() < 100.0 && last.y.abs() < 100.0 && last.z >= 0.0);
        }
        let again = run(4);
        let strip = |v: &[Position]| -> Vec<(String, i64, f64, f64, f64)> {
            v.iter()
                .map(|p| (p.vehicle.clone(), p.t_ns, p.x, p.y, p.z))
                .collect()
        };
        assert_eq!(strip(&got), strip(&again));
        assert_ne!(strip(&got), strip(&run(5)));
    }
}
