//! The window stage's pure core: per vehicle, resamples the irregular track at a fixed `dt` and
//! keeps the last 10 points, completing a [`Window`] at every `stride`-th new grid point. No I/O:
//! the `window` stage drives it live and `touchdown fit` builds labelled sets with it, so both
//! see the same windows.
//!
//! Resampling is [`crate::core::resample::Resampler`] (shared with `touchdown report`).
//! Non-finite, out-of-order and duplicate-time samples are refused with a reason; a gap longer
//! than `max_gap` restarts the vehicle's track; a vehicle not heard from for `evict_after`
//! seconds (wall clock) is forgotten; at most `max_vehicles` are tracked.
//!
//! A source's track numbers ([`Position::track`]) are obeyed: a position of a newer track
//! restarts the vehicle (a reboot: its time may go backwards without being out of order), one
//! of an older track is refused as `stale_track`, and after a position marked `end_of_track`
//! (touchdown) the vehicle is forgotten, so no window is made for a landed aircraft.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

use serde::Deserialize;
use tracing::{debug, info};

use crate::core::msg::{HORIZON, Point, Position, Window, now_ns, validate_id};
use crate::core::resample::Resampler;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindowConfig {
    /// Resampling step, seconds. Models downstream must have been trained at the same dt.
    pub dt: f64,
    /// Emit every `stride`-th window (1 = at every new grid point).
    #[serde(default = "default_stride")]
    pub stride: u32,
    /// Longest gap between samples to interpolate across, seconds; a longer one restarts the track.
    #[serde(default = "default_max_gap")]
    pub max_gap: f64,
    /// Forget a vehicle not heard from for this many wall-clock seconds.
    #[serde(default = "default_evict_after")]
    pub evict_after: f64,
    /// Most vehicles tracked at once.
    #[serde(default = "default_max_vehicles")]
    pub max_vehicles: usize,
    /// Vehicles to accept (exact ids, or prefixes ending in `*`); empty accepts every vehicle.
    #[serde(default)]
    pub allow: Vec<String>,
}

fn default_stride() -> u32 {
    1
}
/// The largest gap (s) a track is resampled across, unless configured otherwise.
pub const DEFAULT_MAX_GAP: f64 = 0.5;

fn default_max_gap() -> f64 {
    DEFAULT_MAX_GAP
}
fn default_evict_after() -> f64 {
    60.0
}
fn default_max_vehicles() -> usize {
    1024
}

impl WindowConfig {
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        if !(self.dt > 0.0 && self.dt.is_finite()) {
            out.push(format!("dt = {} must be > 0 seconds", self.dt));
        }
        if self.stride == 0 {
            out.push("stride must be >= 1".into());
        }
        if self.max_gap.is_nan() || self.max_gap < self.dt {
            out.push(format!(
                "max_gap = {} must be >= dt = {}",
                self.max_gap, self.dt
            ));
        }
        if self.evict_after.is_nan() || self.evict_after <= 0.0 {
            out.push(format!("evict_after = {} must be > 0", self.evict_after));
        }
        if self.max_vehicles == 0 {
            out.push("max_vehicles must be >= 1".into());
        }
        for a in &self.allow {
            if let Err(e) = validate_id("vehicle", a.strip_suffix('*').unwrap_or(a)) {
                out.push(format!("allow: {e}"));
            }
        }
        out
    }
}

struct Track {
    /// The source's track number these points are from.
    track: u32,
    resampler: Resampler,
    points: VecDeque<(i64, Point)>,
    /// Grid points since the buffer first held 10 (after the last restart).
    since_full: u64,
    next_seq: u64,
    last_heard: Instant,
}

/// A sample that was not used, with the counter it goes to.
#[derive(Debug, Clone, PartialEq)]
pub struct Dropped {
    pub reason: &'static str,
    pub detail: String,
}

/// The windowing state of all vehicles (no I/O: what the stage and its tests drive).
pub struct Windower {
    cfg: WindowConfig,
    tracks: HashMap<String, Track>,
    /// Next window number of each landed vehicle.
    landed: HashMap<String, u64>,
    last_sweep: Option<Instant>,
    /// Track restarts after gaps, and evictions, so far.
    pub resets: u64,
    pub evicted: u64,
    /// Restarts on a source's new track number, and tracks ended at touchdown, so far.
    pub new_tracks: u64,
    pub ended: u64,
}

impl Windower {
    pub fn new(cfg: WindowConfig) -> Self {
        Self {
            cfg,
            tracks: HashMap::new(),
            landed: HashMap::new(),
            last_sweep: None,
            resets: 0,
            evicted: 0,
            new_tracks: 0,
            ended: 0,
        }
    }

    pub fn vehicles(&self) -> usize {
        self.tracks.len()
    }

    fn allowed(&self, vehicle: &str) -> bool {
        self.cfg.allow.is_empty()
            || self.cfg.allow.iter().any(|a| match a.strip_suffix('*') {
                Some(prefix) => vehicle.starts_with(prefix),
                None => a == vehicle,
            })
    }

    /// Forgets vehicles silent for longer than `evict_after`, at most once a second.
    fn sweep(&mut self, now: Instant) {
        if self
            .last_sweep
            .is_some_and(|t| now.duration_since(t) < Duration::from_secs(1))
        {
            return;
        }
        self.last_sweep = Some(now);
        let limit = Duration::from_secs_f64(self.cfg.evict_after);
        let before = self.tracks.len();
        self.tracks.retain(|v, t| {
            let keep = now.duration_since(t.last_heard) <= limit;
            if !keep {
                debug!(vehicle = %v, "evicted: silent for more than {limit:?}");
            }
            keep
        });
        self.evicted += (before - self.tracks.len()) as u64;
    }

    /// Feeds one position; returns the windows it completes.
    pub fn push(&mut self, pos: &Position, now: Instant) -> Result<Vec<Window>, Dropped> {
        self.sweep(now);
        if let Err(e) = validate_id("vehicle", &pos.vehicle) {
            return Err(Dropped {
                reason: "invalid_vehicle",
                detail: e.to_string(),
            });
        }
        if !self.allowed(&pos.vehicle) {
            return Err(Dropped {
                reason: "unknown_vehicle",
                detail: format!("vehicle {} not in allow", pos.vehicle),
            });
        }
        if !self.tracks.contains_key(&pos.vehicle) {
            if self.tracks.len() >= self.cfg.max_vehicles {
                return Err(Dropped {
                    reason: "vehicle_limit",
                    detail: format!(
                        "vehicle {} over max_vehicles = {}",
                        pos.vehicle, self.cfg.max_vehicles
                    ),
                });
            }
            self.tracks.insert(
                pos.vehicle.clone(),
                Track {
                    track: pos.track,
                    resampler: Resampler::new(self.cfg.dt, self.cfg.max_gap),
                    points: VecDeque::with_capacity(HORIZON),
                    since_full: 0,
                    next_seq: self.landed.remove(&pos.vehicle).unwrap_or(0),
                    last_heard: now,
                },
            );
        }
        let Some(track) = self.tracks.get_mut(&pos.vehicle) else {
            return Ok(Vec::new());
        };
        if pos.track < track.track {
            return Err(Dropped {
                reason: "stale_track",
                detail: format!(
                    "vehicle {} track {} after track {}",
                    pos.vehicle, pos.track, track.track
                ),
            });
        }
        if pos.track > track.track {
            self.new_tracks += 1;
            info!(vehicle = %pos.vehicle, track = pos.track, t_ns = pos.t_ns, "new track from the source (reboot or new flight)");
            track.track = pos.track;
            track.resampler = Resampler::new(self.cfg.dt, self.cfg.max_gap);
            track.points.clear();
            track.since_full = 0;
        }
        let pushed = track.resampler.push(pos.t_ns, pos.point());
        if pos.end_of_track && pushed.is_err() {
            // The touchdown marker may repeat the last fix: the track ends all the same.
            self.end_track(&pos.vehicle);
            return Ok(Vec::new());
        }
        let accepted = pushed.map_err(|r| Dropped {
            reason: r.name(),
            detail: format!(
                "vehicle {} t_ns {} (last accepted {:?})",
                pos.vehicle,
                pos.t_ns,
                track.resampler.last_time_ns()
            ),
        })?;
        track.last_heard = now;
        if accepted.reset {
            self.resets += 1;
            info!(vehicle = %pos.vehicle, t_ns = pos.t_ns, "track restarted after a gap over {} s", self.cfg.max_gap);
            track.points.clear();
            track.since_full = 0;
        }
        let mut out = Vec::new();
        for (t, p) in accepted.points {
            if track.points.len() == HORIZON {
                track.points.pop_front();
                track.since_full += 1;
            }
            track.points.push_back((t, p));
            if track.points.len() == HORIZON && track.since_full % u64::from(self.cfg.stride) == 0 {
                let mut points = [[0.0; 3]; HORIZON];
                for (slot, (_, q)) in points.iter_mut().zip(&track.points) {
                    *slot = *q;
                }
                out.push(Window {
                    site: pos.site.clone(),
                    vehicle: pos.vehicle.clone(),
                    frame: pos.frame.clone(),
                    dt: self.cfg.dt,
                    max_gap: self.cfg.max_gap,
                    points,
                    t_last_ns: t,
                    seq: track.next_seq,
                    track: track.track,
                    created_ns: now_ns(),
                });
                track.next_seq += 1;
            }
        }
        if pos.end_of_track {
            self.end_track(&pos.vehicle);
        }
        Ok(out)
    }

    /// Forgets a landed vehicle, but not its window numbers: if it flies again they go on, so
    /// (vehicle, seq) names one window (the report's join).
    fn end_track(&mut self, vehicle: &str) {
        if let Some(t) = self.tracks.remove(vehicle) {
            self.ended += 1;
            info!(vehicle, "track ended at touchdown");
            if self.landed.len() >= self.cfg.max_vehicles {
                self.landed.clear();
            }
            self.landed.insert(vehicle.to_string(), t.next_seq);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(stride: u32) -> WindowConfig {
        WindowConfig {
            dt: 0.1,
            stride,
            max_gap: 0.5,
            evict_after: 10.0,
            max_vehicles: 2,
            allow: Vec::new(),
        }
    }

    fn pos(vehicle: &str, t: f64, x: f64) -> Position {
        Position {
            site: "s".into(),
            vehicle: vehicle.into(),
            source: "test".into(),
            frame: "site-enu".into(),
            t_ns: crate::core::resample::secs_to_ns(t),
            recv_ns: 0,
            seq: 0,
            track: 0,
            end_of_track: false,
            x,
            y: 2.0 * x,
            z: 1.0,
        }
    }

    #[test]
    fn emits_the_last_ten_grid_points_once_full() {
        let mut w = Windower::new(cfg(1));
        let now = Instant::now();
        let mut got = Vec::new();
        // Samples every 0.05 s with x = t: grid points at 0.0, 0.1, ... have x = t.
        for i in 0..=40 {
            let t = i as f64 * 0.05;
            got.extend(w.push(&pos("a", t, t), now).unwrap());
        }
        // Grid 0.0..=2.0 is 21 points: windows end at 0.9, 1.0, ..., 2.0.
        assert_eq!(got.len(), 12);
        let first = &got[0];
        assert_eq!(first.t_last_ns, 900_000_000);
        assert_eq!(first.seq, 0);
        for (k, p) in first.points.iter().enumerate() {
            assert!((p[0] - k as f64 * 0.1).abs() < 1e-9 && (p[1] - 2.0 * p[0]).abs() < 1e-9);
        }
        assert_eq!(got[11].seq, 11);
        assert_eq!(got[11].t_last_ns, 2_000_000_000);
    }

    #[test]
    fn vehicles_outside_the_allow_list_are_dropped() {
        let mut w = Windower::new(WindowConfig {
            allow: vec!["uas-1".into(), "sim-*".into()],
            ..cfg(1)
        });
        let now = Instant::now();
        w.push(&pos("uas-1", 0.0, 0.0), now).unwrap();
        w.push(&pos("sim-linear-4", 0.0, 0.0), now).unwrap();
        let d = w.push(&pos("uas-2", 0.0, 0.0), now).unwrap_err();
        assert_eq!(d.reason, "unknown_vehicle");
        assert!(d.detail.contains("uas-2"));
    }

    #[test]
    fn stride_skips_windows() {
        let mut w = Windower::new(cfg(5));
        let now = Instant::now();
        let n: usize = (0..=40)
            .map(|i| w.push(&pos("a", i as f64 * 0.05, 0.0), now).unwrap().len())
            .sum();
        assert_eq!(n, 3); // windows ending at 0.9, 1.4, 1.9
    }

    #[test]
    fn bad_samples_are_dropped_with_a_reason_and_tracks_survive() {
        let mut w = Windower::new(cfg(1));
        let now = Instant::now();
        for i in 0..10 {
            w.push(&pos("a", i as f64 * 0.1, 0.0), now).unwrap();
        }
        let reason = |r: Result<Vec<Window>, Dropped>| r.unwrap_err().reason;
        assert_eq!(reason(w.push(&pos("a", 0.5, 0.0), now)), "out_of_order");
        assert_eq!(reason(w.push(&pos("a", 0.9, 0.0), now)), "duplicate_time");
        assert_eq!(reason(w.push(&pos("a", 0.95, f64::NAN), now)), "non_finite");
        assert_eq!(
            reason(w.push(&pos("a/b", 1.0, 0.0), now)),
            "invalid_vehicle"
        );
        // The track is intact: the next good sample completes the window ending at 1.0.
        let ws = w.push(&pos("a", 1.0, 0.0), now).unwrap();
        assert_eq!(ws.len(), 1);
        assert_eq!(ws[0].seq, 1);
    }

    /// A reboot (track 1, time starting again) restarts the vehicle instead of being dropped as
    /// out of order; a late fix of track 0 is stale; after a touchdown marker nothing more is
    /// windowed until the vehicle flies again, and window numbers go on.
    #[test]
    fn source_tracks_restart_and_end_the_vehicle() {
        let mut w = Windower::new(cfg(1));
        let now = Instant::now();
        let at = |t: f64, track: u32, end: bool| Position {
            track,
            end_of_track: end,
            ..pos("a", t, t)
        };
        let n0: usize = (0..12)
            .map(|i| {
                w.push(&at(10.0 + i as f64 * 0.1, 0, false), now)
                    .unwrap()
                    .len()
            })
            .sum();
        assert_eq!(n0, 3);
        // Rebooted: time from 0 again, track 1. Without the track number this is out_of_order.
        let n1: Vec<Window> = (0..10)
            .flat_map(|i| w.push(&at(i as f64 * 0.1, 1, false), now).unwrap())
            .collect();
        assert_eq!(n1.len(), 1);
        assert_eq!(
            (n1[0].seq, n1[0].track, n1[0].t_last_ns),
            (3, 1, 900_000_000)
        );
        assert_eq!(w.new_tracks, 1);
        assert_eq!(
            w.push(&at(11.5, 0, false), now).unwrap_err().reason,
            "stale_track"
        );
        // Touchdown (the marker repeats the last fix): the vehicle is forgotten.
        assert!(w.push(&at(0.9, 1, true), now).unwrap().is_empty());
        assert_eq!((w.ended, w.vehicles()), (1, 0));
        // Flying again (track 2): a fresh track, numbers going on from 4.
        let n2: Vec<Window> = (0..10)
            .flat_map(|i| w.push(&at(5.0 + i as f64 * 0.1, 2, false), now).unwrap())
            .collect();
        assert_eq!(n2.len(), 1);
        assert_eq!((n2[0].seq, n2[0].track), (4, 2));
    }

    #[test]
    fn gaps_restart_and_silent_vehicles_are_evicted() {
        let mut w = Windower::new(cfg(1));
        let t0 = Instant::now();
        for i in 0..10 {
            w.push(&pos("a", i as f64 * 0.1, 0.0), t0).unwrap();
        }
        // A 1 s gap: the track restarts, so the next window needs 10 new points.
        assert!(w.push(&pos("a", 1.9, 0.0), t0).unwrap().is_empty());
        assert_eq!(w.resets, 1);
        let more: usize = (1..=9)
            .map(|i| {
                w.push(&pos("a", 1.9 + i as f64 * 0.1, 0.0), t0)
                    .unwrap()
                    .len()
            })
            .sum();
        assert_eq!(more, 1);
        // Vehicle limit 2: a third vehicle is refused while both are fresh...
        w.push(&pos("b", 0.0, 0.0), t0).unwrap();
        assert_eq!(
            w.push(&pos("c", 0.0, 0.0), t0).unwrap_err().reason,
            "vehicle_limit"
        );
        // ...and accepted once the others have been silent for longer than evict_after.
        let later = t0 + Duration::from_secs(11);
        w.push(&pos("c", 0.0, 0.0), later).unwrap();
        assert_eq!(w.evicted, 2);
        assert_eq!(w.vehicles(), 1);
    }
}
