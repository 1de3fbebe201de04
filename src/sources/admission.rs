//! What every live fix passes before it is published: the per-vehicle guard shared by the live
//! sources (`mavlink`, `natnet`). Pure: time comes in as arguments, so its tests drive it.
//!
//! In order: a per-vehicle rate cap (a token bucket of `max_rate` fixes a second, one second
//! deep), so that one flooding aircraft cannot fill the queue every vehicle shares; non-finite
//! coordinates; a landed vehicle's fixes (nothing is predicted on the ground); time: a step back
//! of more than `reboot_backstep` seconds is a reboot and starts a new track, a smaller one is
//! `out_of_order`, an equal one `duplicate_time`; and a jump farther than `max_speed` allows
//! since the last accepted fix. After `jump_reset` jumps in a row the vehicle is taken to be
//! where the fixes say (a relocalised estimate) and a new track starts there.

use std::collections::HashMap;
use std::time::Instant;

use serde::Deserialize;

use crate::core::msg::Point;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdmissionConfig {
    /// Most fixes a second accepted from one vehicle (0 = no cap).
    #[serde(default = "default_max_rate")]
    pub max_rate: f64,
    /// Fastest plausible speed, m/s; a fix implying more is a `jump` (0 = no check).
    #[serde(default = "default_max_speed")]
    pub max_speed: f64,
    /// A step back in vehicle time longer than this (seconds) is a reboot: a new track.
    #[serde(default = "default_reboot_backstep")]
    pub reboot_backstep: f64,
    /// Consecutive jumps after which the vehicle restarts where the fixes are.
    #[serde(default = "default_jump_reset")]
    pub jump_reset: u32,
    /// Most vehicles one source tracks; fixes of more are dropped (`vehicle_limit`), so ids
    /// from the network cannot grow its state without bound.
    #[serde(default = "default_max_vehicles")]
    pub max_vehicles: usize,
}

fn default_max_rate() -> f64 {
    // Motion capture and fast autopilot streams send 100-120 Hz (the demo's Tello flights).
    250.0
}
fn default_max_speed() -> f64 {
    60.0
}
fn default_reboot_backstep() -> f64 {
    1.0
}
fn default_jump_reset() -> u32 {
    5
}
fn default_max_vehicles() -> usize {
    1024
}

impl Default for AdmissionConfig {
    fn default() -> Self {
        Self {
            max_rate: default_max_rate(),
            max_speed: default_max_speed(),
            reboot_backstep: default_reboot_backstep(),
            jump_reset: default_jump_reset(),
            max_vehicles: default_max_vehicles(),
        }
    }
}

impl AdmissionConfig {
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        for (k, v) in [
            ("max_rate", self.max_rate),
            ("max_speed", self.max_speed),
            ("reboot_backstep", self.reboot_backstep),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                out.push(format!("{k} = {v} must be >= 0"));
            }
        }
        if self.jump_reset == 0 {
            out.push("jump_reset must be >= 1".into());
        }
        if self.max_vehicles == 0 {
            out.push("max_vehicles must be >= 1".into());
        }
        out
    }
}

/// A fix that passed: where it goes in its vehicle's stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Admitted {
    pub track: u32,
    pub seq: u64,
}

/// A fix that did not pass, with the counter it goes to.
#[derive(Debug, Clone, PartialEq)]
pub struct Refused {
    pub reason: &'static str,
    pub detail: String,
}

fn refused(reason: &'static str, detail: String) -> Refused {
    Refused { reason, detail }
}

/// The touchdown marker of a vehicle: its last accepted fix, to publish as `end_of_track`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Touchdown {
    pub t_ns: i64,
    pub point: Point,
    pub admitted: Admitted,
}

#[derive(Debug, Default)]
struct Vehicle {
    track: u32,
    next_seq: u64,
    last: Option<(i64, Point)>,
    jumps_in_row: u32,
    landed: bool,
    tokens: f64,
    refilled: Option<Instant>,
}

/// The guard's state for every vehicle of one source.
#[derive(Debug)]
pub struct Admission {
    cfg: AdmissionConfig,
    vehicles: HashMap<String, Vehicle>,
    /// New tracks started on a reboot or after a run of jumps, so far.
    pub reboots: u64,
    pub relocalised: u64,
}

impl Admission {
    pub fn new(cfg: AdmissionConfig) -> Self {
        Self {
            cfg,
            vehicles: HashMap::new(),
            reboots: 0,
            relocalised: 0,
        }
    }

    /// Whether `vehicle` is tracked, or can be.
    pub fn has_room_for(&self, vehicle: &str) -> bool {
        self.vehicles.contains_key(vehicle) || self.vehicles.len() < self.cfg.max_vehicles
    }

    /// Judges one fix of `vehicle` at vehicle time `t_ns`, received at `now`.
    pub fn admit(
        &mut self,
        vehicle: &str,
        t_ns: i64,
        point: Point,
        now: Instant,
    ) -> Result<Admitted, Refused> {
        if !self.has_room_for(vehicle) {
            return Err(refused(
                "vehicle_limit",
                format!(
                    "vehicle {vehicle} over max_vehicles = {}",
                    self.cfg.max_vehicles
                ),
            ));
        }
        let cfg = &self.cfg;
        let v = self.vehicles.entry(vehicle.to_string()).or_default();
        if cfg.max_rate > 0.0 {
            let depth = cfg.max_rate.max(1.0);
            v.tokens = match v.refilled {
                None => depth,
                Some(t) => {
                    (v.tokens + now.duration_since(t).as_secs_f64() * cfg.max_rate).min(depth)
                }
            };
            v.refilled = Some(now);
            if v.tokens < 1.0 {
                return Err(refused(
                    "rate_limited",
                    format!("vehicle {vehicle} over max_rate = {} fixes/s", cfg.max_rate),
                ));
            }
            v.tokens -= 1.0;
        }
        if !point.iter().all(|c| c.is_finite()) {
            return Err(refused(
                "non_finite",
                format!("vehicle {vehicle} at {point:?}"),
            ));
        }
        if v.landed {
            return Err(refused(
                "on_ground",
                format!("vehicle {vehicle} has landed"),
            ));
        }
        if let Some((t0, p0)) = v.last {
            // i128: vehicle times come from the network and may be anywhere in i64.
            let back_ns = i128::from(t0) - i128::from(t_ns);
            if back_ns as f64 > cfg.reboot_backstep * 1e9 {
                self.reboots += 1;
                v.track += 1;
                v.last = None;
                v.jumps_in_row = 0;
                tracing::info!(
                    vehicle,
                    track = v.track,
                    from_ns = t0,
                    to_ns = t_ns,
                    "vehicle time went back: reboot, new track"
                );
            } else if back_ns > 0 {
                return Err(refused(
                    "out_of_order",
                    format!("vehicle {vehicle} t_ns {t_ns} after {t0}"),
                ));
            } else if back_ns == 0 {
                return Err(refused(
                    "duplicate_time",
                    format!("vehicle {vehicle} t_ns {t_ns} again"),
                ));
            } else if cfg.max_speed > 0.0 {
                let dist = ((point[0] - p0[0]).powi(2)
                    + (point[1] - p0[1]).powi(2)
                    + (point[2] - p0[2]).powi(2))
                .sqrt();
                let secs = (-back_ns) as f64 / 1e9;
                if dist > cfg.max_speed * secs {
                    v.jumps_in_row += 1;
                    if v.jumps_in_row < cfg.jump_reset {
                        return Err(refused(
                            "jump",
                            format!(
                                "vehicle {vehicle} moved {dist:.1} m in {secs:.3} s (max_speed = {} m/s)",
                                cfg.max_speed
                            ),
                        ));
                    }
                    self.relocalised += 1;
                    v.track += 1;
                    tracing::warn!(
                        vehicle,
                        track = v.track,
                        "{} jumps in a row: taking the new position, new track",
                        v.jumps_in_row
                    );
                }
            }
        }
        v.jumps_in_row = 0;
        v.last = Some((t_ns, point));
        let a = Admitted {
            track: v.track,
            seq: v.next_seq,
        };
        v.next_seq += 1;
        Ok(a)
    }

    /// The vehicle reports it is on the ground. The first time after flying, its touchdown
    /// marker (the last accepted fix, with the next seq) ends the track.
    pub fn landed(&mut self, vehicle: &str) -> Option<Touchdown> {
        let v = self.vehicles.entry(vehicle.to_string()).or_default();
        if v.landed {
            return None;
        }
        v.landed = true;
        let (t_ns, point) = v.last?;
        let admitted = Admitted {
            track: v.track,
            seq: v.next_seq,
        };
        v.next_seq += 1;
        Some(Touchdown {
            t_ns,
            point,
            admitted,
        })
    }

    /// Starts a new track for the vehicle now (its fixes change clock or origin).
    pub fn restart(&mut self, vehicle: &str) {
        let v = self.vehicles.entry(vehicle.to_string()).or_default();
        if v.last.take().is_some() {
            v.track += 1;
        }
        v.jumps_in_row = 0;
    }

    /// The vehicle reports it is flying (or taking off): after a touchdown, a new track.
    pub fn airborne(&mut self, vehicle: &str) {
        let v = self.vehicles.entry(vehicle.to_string()).or_default();
        if v.landed {
            v.landed = false;
            if v.last.is_some() {
                v.track += 1;
            }
            v.last = None;
            v.jumps_in_row = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    const S: i64 = 1_000_000_000;

    fn reasons(a: &mut Admission, fixes: &[(i64, Point)], now: Instant) -> Vec<String> {
        fixes
            .iter()
            .map(|(t, p)| match a.admit("v", *t, *p, now) {
                Ok(x) => format!("ok t{} s{}", x.track, x.seq),
                Err(r) => r.reason.to_string(),
            })
            .collect()
    }

    #[test]
    fn time_back_is_a_reboot_or_out_of_order_and_jumps_are_refused() {
        let mut a = Admission::new(AdmissionConfig {
            max_rate: 0.0,
            max_speed: 10.0,
            ..AdmissionConfig::default()
        });
        let now = Instant::now();
        let got = reasons(
            &mut a,
            &[
                (100 * S, [0.0; 3]),
                (100 * S + S / 10, [0.5, 0.0, 0.0]),
                (100 * S + S / 20, [0.5, 0.0, 0.0]), // 50 ms back: out of order
                (100 * S + S / 10, [0.5, 0.0, 0.0]), // same time
                (100 * S + S / 5, [50.0, 0.0, 0.0]), // 49.5 m in 0.1 s
                (100 * S + S / 5, [f64::NAN, 0.0, 0.0]),
                (S, [0.0; 3]), // 99 s back: rebooted
                (S + S / 10, [0.1, 0.0, 0.0]),
            ],
            now,
        );
        assert_eq!(
            got,
            [
                "ok t0 s0",
                "ok t0 s1",
                "out_of_order",
                "duplicate_time",
                "jump",
                "non_finite",
                "ok t1 s2",
                "ok t1 s3"
            ]
        );
        assert_eq!(a.reboots, 1);
    }

    #[test]
    fn a_run_of_jumps_relocalises_on_a_new_track() {
        let mut a = Admission::new(AdmissionConfig {
            max_rate: 0.0,
            max_speed: 10.0,
            jump_reset: 3,
            ..AdmissionConfig::default()
        });
        let now = Instant::now();
        let fixes: Vec<(i64, Point)> = (0..5)
            .map(|i| {
                (
                    i * S / 10,
                    if i == 0 {
                        [0.0; 3]
                    } else {
                        [500.0 + i as f64 * 0.1, 0.0, 0.0]
                    },
                )
            })
            .collect();
        assert_eq!(
            reasons(&mut a, &fixes, now),
            ["ok t0 s0", "jump", "jump", "ok t1 s1", "ok t1 s2"]
        );
        assert_eq!(a.relocalised, 1);
    }

    /// A flood is capped per vehicle: 1000 fixes in one instant pass only the bucket's depth,
    /// another vehicle is untouched, and the cap refills with time.
    #[test]
    fn the_rate_cap_is_per_vehicle() {
        let mut a = Admission::new(AdmissionConfig {
            max_rate: 50.0,
            max_speed: 0.0,
            ..AdmissionConfig::default()
        });
        let now = Instant::now();
        let passed = (0..1000)
            .filter(|i| a.admit("flood", *i, [0.0; 3], now).is_ok())
            .count();
        assert_eq!(passed, 50);
        assert!(a.admit("calm", 0, [0.0; 3], now).is_ok());
        let later = now + Duration::from_millis(100);
        let more = (1000..1100)
            .filter(|i| a.admit("flood", *i, [0.0; 3], later).is_ok())
            .count();
        assert_eq!(more, 5);
    }

    #[test]
    fn touchdown_ends_the_track_and_takeoff_starts_the_next() {
        let mut a = Admission::new(AdmissionConfig::default());
        let now = Instant::now();
        assert!(a.landed("v").is_none(), "no fix yet: nothing to end");
        a.airborne("v");
        a.admit("v", S, [1.0, 2.0, 3.0], now).unwrap();
        let td = a.landed("v").unwrap();
        assert_eq!(
            (td.t_ns, td.point, td.admitted),
            (S, [1.0, 2.0, 3.0], Admitted { track: 0, seq: 1 })
        );
        assert!(a.landed("v").is_none(), "reported once");
        assert_eq!(
            a.admit("v", 2 * S, [0.0; 3], now).unwrap_err().reason,
            "on_ground"
        );
        a.airborne("v");
        assert_eq!(
            a.admit("v", 3 * S, [0.0; 3], now).unwrap(),
            Admitted { track: 1, seq: 2 }
        );
    }
}
