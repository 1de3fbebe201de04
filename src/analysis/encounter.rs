//! Encounters with a known truth, built from recorded flights (`touchdown flights pair`).
//!
//! Each scenario takes flight A at an instant it is moving and flight B (another flight) at the
//! candidate instant best suited to the scenario's geometry: B is turned about the vertical
//! and moved horizontally (heights untouched) so that at A's instant the two head at each other
//! (head-on), cross at right angles (crossing) or fly the same way at different speeds
//! (overtake), and are the planned miss distance apart across their relative velocity, so that
//! on straight tracks that instant is their closest approach. B is shifted in time to meet A
//! there. Scenarios alternate losses of separation (miss below 0.8·DTHR) and near misses
//! (1.2–2·DTHR), each `spacing` metres from the others, all starting at log time 0 (to be
//! replayed on the log's clock).
//!
//! The truth is never the plan: [`truth`] judges the recorded tracks themselves, resampled at
//! a step, against the same well-clear volume as the conflict stage.

use std::collections::BTreeMap;
use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

use crate::core::msg::Point;
use crate::core::resample::lerp;
use crate::core::wellclear::WellClear;
use crate::formats::flight_log::LoggedFlight;

#[derive(Debug, Error)]
pub enum EncounterError {
    #[error(
        "flights pair needs at least two flights with {need:.0} s of moving track, found {found}"
    )]
    TooFewFlights { need: f64, found: usize },
    #[error("flights pair: {0}")]
    Spec(String),
}

/// The relative geometry of a scenario at its planned instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Geometry {
    HeadOn,
    Crossing,
    Overtake,
}

impl Geometry {
    pub fn name(self) -> &'static str {
        match self {
            Geometry::HeadOn => "head-on",
            Geometry::Crossing => "crossing",
            Geometry::Overtake => "overtake",
        }
    }

    /// B's heading relative to A's.
    fn turn(self) -> f64 {
        match self {
            Geometry::HeadOn => PI,
            Geometry::Crossing => PI / 2.0,
            Geometry::Overtake => 0.0,
        }
    }

    /// Relative horizontal speed of A at speed `a` and B at `b` in this geometry.
    fn closing(self, a: f64, b: f64) -> f64 {
        match self {
            Geometry::HeadOn => a + b,
            Geometry::Crossing => a.hypot(b),
            Geometry::Overtake => (a - b).abs(),
        }
    }
}

/// How scenarios are built.
#[derive(Debug, Clone)]
pub struct PairSpec {
    pub count: usize,
    pub seed: u64,
    /// The well-clear volume's horizontal and vertical thresholds, m (miss distances are
    /// planned in DTHR; B's height at the instant is within ZTHR/2 of A's).
    pub dthr: f64,
    pub zthr: f64,
    /// Metres between scenarios.
    pub spacing: f64,
    /// Candidate instants of B tried per scenario.
    pub candidates: usize,
    /// Horizontal speed at which a flight counts as moving, m/s.
    pub min_speed: f64,
    /// Track each flight has before its instant, s (so that windows and predictions exist
    /// well before the encounter).
    pub lead_in: f64,
}

impl Default for PairSpec {
    fn default() -> Self {
        Self {
            count: 12,
            seed: 0,
            dthr: 0.5,
            zthr: 0.3,
            spacing: 100.0,
            candidates: 400,
            min_speed: 0.15,
            lead_in: 6.0,
        }
    }
}

/// One scenario: which flights, how they were placed, what was planned.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub index: usize,
    pub vehicle_a: String,
    pub vehicle_b: String,
    pub flight_a: String,
    pub flight_b: String,
    pub geometry: Geometry,
    /// Planned miss distance, m, and whether it is a planned loss of separation.
    pub planned_miss: f64,
    pub planned_loss: bool,
    /// Log time of the planned closest approach, s.
    pub t_planned: f64,
}

/// A flight's samples in time order (duplicated stamps dropped), for interpolation.
#[derive(Debug, Clone)]
pub struct Track {
    pub id: String,
    pub t: Vec<f64>,
    pub p: Vec<Point>,
}

impl Track {
    pub fn of(f: &LoggedFlight) -> Self {
        let mut s = f.samples.clone();
        s.sort_by(|a, b| a.0.total_cmp(&b.0));
        s.dedup_by(|b, a| b.0 <= a.0);
        Self {
            id: f.id.clone(),
            t: s.iter().map(|x| x.0).collect(),
            p: s.iter().map(|x| x.1).collect(),
        }
    }

    pub fn span(&self) -> Option<(f64, f64)> {
        Some((*self.t.first()?, *self.t.last()?))
    }

    /// The position at `t`, linearly between samples; None outside the track.
    pub fn at(&self, t: f64) -> Option<Point> {
        let (a, b) = self.span()?;
        if !(a..=b).contains(&t) {
            return None;
        }
        let i = self
            .t
            .partition_point(|x| *x <= t)
            .clamp(1, self.t.len().max(2) - 1);
        if self.t.len() == 1 {
            return Some(self.p[0]);
        }
        let (t0, t1) = (self.t[i - 1], self.t[i]);
        let f = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
        Some(lerp(self.p[i - 1], self.p[i], f.clamp(0.0, 1.0)))
    }

    /// Velocity at `t`: the central difference over ±`half` seconds, clipped to the track.
    pub fn velocity(&self, t: f64, half: f64) -> Option<Point> {
        let (a, b) = self.span()?;
        let (lo, hi) = ((t - half).max(a), (t + half).min(b));
        if hi <= lo {
            return None;
        }
        let (p0, p1) = (self.at(lo)?, self.at(hi)?);
        Some(std::array::from_fn(|i| (p1[i] - p0[i]) / (hi - lo)))
    }
}

fn speed_xy(v: Point) -> f64 {
    v[0].hypot(v[1])
}

/// A moving instant of a track: its time, position and velocity.
#[derive(Debug, Clone, Copy)]
struct Instant {
    t: f64,
    p: Point,
    v: Point,
}

/// The instants of `track`, every 0.1 s from `lead_in` after its start to 2 s before its end,
/// at which it moves at `min_speed` or more.
fn moving_instants(track: &Track, spec: &PairSpec) -> Vec<Instant> {
    let Some((a, b)) = track.span() else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let mut t = a + spec.lead_in;
    while t <= b - 2.0 {
        if let (Some(p), Some(v)) = (track.at(t), track.velocity(t, 0.25))
            && speed_xy(v) >= spec.min_speed
        {
            out.push(Instant { t, p, v });
        }
        t += 0.1;
    }
    out
}

/// Builds `spec.count` scenarios from `flights`: the log (two flights a scenario, ids
/// `s000a`, `s000b`, …) and what each scenario planned.
pub fn pair(
    flights: &[LoggedFlight],
    spec: &PairSpec,
) -> Result<(Vec<LoggedFlight>, Vec<Scenario>), EncounterError> {
    if !(spec.dthr > 0.0 && spec.zthr > 0.0 && spec.spacing > 0.0 && spec.candidates > 0) {
        return Err(EncounterError::Spec(
            "dthr, zthr, spacing and candidates must be > 0".into(),
        ));
    }
    let tracks: Vec<Track> = flights.iter().map(Track::of).collect();
    let instants: Vec<Vec<Instant>> = tracks.iter().map(|t| moving_instants(t, spec)).collect();
    let usable: Vec<usize> = (0..tracks.len())
        .filter(|&i| !instants[i].is_empty())
        .collect();
    if usable.len() < 2 {
        return Err(EncounterError::TooFewFlights {
            need: spec.lead_in + 2.0,
            found: usable.len(),
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let geometries = [Geometry::HeadOn, Geometry::Crossing, Geometry::Overtake];
    let mut log = Vec::new();
    let mut scenarios = Vec::new();
    for i in 0..spec.count {
        let geometry = geometries[i % geometries.len()];
        let planned_loss = i % 2 == 0;
        let fa = usable[i % usable.len()];
        let ia = instants[fa][rng.random_range(0..instants[fa].len())];
        let miss = if planned_loss {
            rng.random_range(0.0..0.8) * spec.dthr
        } else {
            rng.random_range(1.2..2.0) * spec.dthr
        };
        // B: the candidate (another flight's moving instant, at about A's height) with the
        // largest closing speed in this geometry; the first candidate if none is at the height.
        let mut best: Option<(f64, usize, Instant)> = None;
        for _ in 0..spec.candidates {
            let fb = usable[rng.random_range(0..usable.len())];
            if fb == fa {
                continue;
            }
            let ib = instants[fb][rng.random_range(0..instants[fb].len())];
            let level = (ib.p[2] - ia.p[2]).abs() <= spec.zthr / 2.0;
            let score =
                geometry.closing(speed_xy(ia.v), speed_xy(ib.v)) + if level { 1e6 } else { 0.0 };
            if best.as_ref().is_none_or(|b| score > b.0) {
                best = Some((score, fb, ib));
            }
        }
        let Some((_, fb, ib)) = best else {
            return Err(EncounterError::TooFewFlights {
                need: spec.lead_in + 2.0,
                found: 1,
            });
        };
        // Turn B about the vertical through its instant's position so its heading is A's
        // turned by the geometry's angle.
        let heading = |v: Point| v[1].atan2(v[0]);
        let rot = heading(ia.v) + geometry.turn() - heading(ib.v);
        let (c, s) = (rot.cos(), rot.sin());
        let turn = |p: Point| -> Point {
            let (dx, dy) = (p[0] - ib.p[0], p[1] - ib.p[1]);
            [ib.p[0] + c * dx - s * dy, ib.p[1] + s * dx + c * dy, p[2]]
        };
        let vb = [c * ib.v[0] - s * ib.v[1], s * ib.v[0] + c * ib.v[1]];
        // A − B across the relative velocity, `miss` long.
        let rel = [ia.v[0] - vb[0], ia.v[1] - vb[1]];
        let n = rel[0].hypot(rel[1]);
        let across = if n > 1e-9 {
            [-rel[1] / n, rel[0] / n]
        } else {
            [0.0, 1.0]
        };
        let target = [ia.p[0] - miss * across[0], ia.p[1] - miss * across[1]];
        let (ta0, _) = tracks[fa].span().unwrap_or((0.0, 0.0));
        let (tb0, _) = tracks[fb].span().unwrap_or((0.0, 0.0));
        // Log time: A from 0; B so that its instant falls on A's. The scenario then starts
        // at 0 at its earliest.
        let shift_b = (ia.t - ta0) - ib.t;
        let start = (tb0 + shift_b).min(0.0);
        let ox = i as f64 * spec.spacing;
        let (va, vbid) = (format!("s{i:03}a"), format!("s{i:03}b"));
        log.push(LoggedFlight {
            id: va.clone(),
            samples: tracks[fa]
                .t
                .iter()
                .zip(&tracks[fa].p)
                .map(|(t, p)| (t - ta0 - start, [p[0] + ox, p[1], p[2]]))
                .collect(),
        });
        log.push(LoggedFlight {
            id: vbid.clone(),
            samples: tracks[fb]
                .t
                .iter()
                .zip(&tracks[fb].p)
                .map(|(t, p)| {
                    let q = turn(*p);
                    (
                        t + shift_b - start,
                        [
                            q[0] - ib.p[0] + target[0] + ox,
                            q[1] - ib.p[1] + target[1],
                            q[2],
                        ],
                    )
                })
                .collect(),
        });
        scenarios.push(Scenario {
            index: i,
            vehicle_a: va,
            vehicle_b: vbid,
            flight_a: tracks[fa].id.clone(),
            flight_b: tracks[fb].id.clone(),
            geometry,
            planned_miss: miss,
            planned_loss,
            t_planned: ia.t - ta0 - start,
        });
    }
    Ok((log, scenarios))
}

/// A loss of separation in the recorded tracks: pair `a < b`, when it began and ended (log
/// time, s) and the least horizontal distance during it.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthConflict {
    pub a: String,
    pub b: String,
    pub start: f64,
    pub end: f64,
    pub min_horizontal: f64,
}

/// Every loss of separation between any two of `flights`, judged every `dt` seconds on the
/// tracks themselves (velocity: central differences over ±0.1 s). Violations less than 0.5 s
/// apart are one conflict. Pairs whose horizontal extents never come within reach are skipped.
pub fn truth(flights: &[LoggedFlight], volume: &WellClear, dt: f64) -> Vec<TruthConflict> {
    let tracks: Vec<Track> = flights.iter().map(Track::of).collect();
    // Each track's horizontal box, grown by what a violation can reach: DTHR plus 10 m/s of
    // closing for TTHR (modified tau reaches beyond DTHR only when closing).
    let reach = volume.dthr + 10.0 * volume.tthr;
    let boxes: Vec<Option<[f64; 4]>> = tracks
        .iter()
        .map(|t| {
            let first = t.p.first()?;
            Some(
                t.p.iter()
                    .fold([first[0], first[0], first[1], first[1]], |b, p| {
                        [
                            b[0].min(p[0]),
                            b[1].max(p[0]),
                            b[2].min(p[1]),
                            b[3].max(p[1]),
                        ]
                    }),
            )
        })
        .collect();
    let mut out = Vec::new();
    for i in 0..tracks.len() {
        for j in i + 1..tracks.len() {
            let (Some(bi), Some(bj)) = (boxes[i], boxes[j]) else {
                continue;
            };
            if bi[0] - reach > bj[1]
                || bj[0] - reach > bi[1]
                || bi[2] - reach > bj[3]
                || bj[2] - reach > bi[3]
            {
                continue;
            }
            let (ta, tb) = (&tracks[i], &tracks[j]);
            let (Some((a0, a1)), Some((b0, b1))) = (ta.span(), tb.span()) else {
                continue;
            };
            let (lo, hi) = (a0.max(b0), a1.min(b1));
            let (first, second) = if ta.id < tb.id { (ta, tb) } else { (tb, ta) };
            let mut open: Option<TruthConflict> = None;
            let mut k = 0usize;
            loop {
                let t = lo + k as f64 * dt;
                if t > hi {
                    break;
                }
                k += 1;
                let (Some(pa), Some(pb), Some(va), Some(vb)) = (
                    first.at(t),
                    second.at(t),
                    first.velocity(t, 0.1),
                    second.velocity(t, 0.1),
                ) else {
                    continue;
                };
                let s: Point = std::array::from_fn(|x| pa[x] - pb[x]);
                let v: Point = std::array::from_fn(|x| va[x] - vb[x]);
                if !volume.violated(s, v) {
                    continue;
                }
                let h = s[0].hypot(s[1]);
                match &mut open {
                    Some(c) if t - c.end < 0.5 => {
                        c.end = t;
                        c.min_horizontal = c.min_horizontal.min(h);
                    }
                    _ => {
                        if let Some(c) = open.take() {
                            out.push(c);
                        }
                        open = Some(TruthConflict {
                            a: first.id.clone(),
                            b: second.id.clone(),
                            start: t,
                            end: t,
                            min_horizontal: h,
                        });
                    }
                }
            }
            out.extend(open);
        }
    }
    out.sort_by(|x, y| {
        (&x.a, &x.b)
            .cmp(&(&y.a, &y.b))
            .then(x.start.total_cmp(&y.start))
    });
    out
}

/// The scenarios and, per scenario, its truth (first violation and the least horizontal
/// distance over its conflicts) as CSV rows.
pub fn scenarios_csv(scenarios: &[Scenario], truth: &[TruthConflict]) -> String {
    let mut by_pair: BTreeMap<(&str, &str), Vec<&TruthConflict>> = BTreeMap::new();
    for c in truth {
        by_pair.entry((&c.a, &c.b)).or_default().push(c);
    }
    let mut out = String::from(
        "scenario,vehicle_a,vehicle_b,flight_a,flight_b,geometry,planned_miss_m,planned_loss,t_planned_s,conflicts,t_first_violation_s,min_horizontal_m\n",
    );
    for s in scenarios {
        let cs = by_pair
            .get(&(s.vehicle_a.as_str(), s.vehicle_b.as_str()))
            .cloned()
            .unwrap_or_default();
        let first = cs
            .first()
            .map(|c| format!("{:.2}", c.start))
            .unwrap_or_default();
        let min = cs
            .iter()
            .map(|c| c.min_horizontal)
            .fold(f64::INFINITY, f64::min);
        let min = if min.is_finite() {
            format!("{min:.3}")
        } else {
            String::new()
        };
        out.push_str(&format!(
            "{},{},{},{},{},{},{:.3},{},{:.2},{},{},{}\n",
            s.index,
            s.vehicle_a,
            s.vehicle_b,
            s.flight_a,
            s.flight_b,
            s.geometry.name(),
            s.planned_miss,
            s.planned_loss,
            s.t_planned,
            cs.len(),
            first,
            min
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A straight flight along +x at `speed`, 100 Hz for `secs`, at height 1.
    fn straight(id: &str, speed: f64, secs: f64) -> LoggedFlight {
        LoggedFlight {
            id: id.into(),
            samples: (0..=(secs * 100.0) as usize)
                .map(|i| {
                    let t = i as f64 * 0.01;
                    (t, [speed * t, 0.0, 1.0])
                })
                .collect(),
        }
    }

    fn volume() -> WellClear {
        WellClear {
            dthr: 0.5,
            tthr: 1.0,
            zthr: 0.3,
            tcoa: 0.0,
        }
    }

    /// On straight tracks the plan holds: at the planned instant the pair is the planned miss
    /// apart, at its closest approach; losses are found by the truth and near misses are not.
    #[test]
    fn straight_scenarios_pass_at_the_planned_miss_and_the_truth_agrees() {
        let flights = [straight("f", 0.4, 20.0), straight("g", 0.3, 20.0)];
        let spec = PairSpec {
            count: 6,
            ..PairSpec::default()
        };
        let (log, scenarios) = pair(&flights, &spec).unwrap();
        assert_eq!(log.len(), 12);
        let tracks: BTreeMap<String, Track> =
            log.iter().map(|f| (f.id.clone(), Track::of(f))).collect();
        let truth = truth(&log, &volume(), 0.05);
        for s in &scenarios {
            let (a, b) = (&tracks[&s.vehicle_a], &tracks[&s.vehicle_b]);
            let sep = |t: f64| {
                let (p, q) = (a.at(t).unwrap(), b.at(t).unwrap());
                (p[0] - q[0]).hypot(p[1] - q[1])
            };
            let at = sep(s.t_planned);
            assert!((at - s.planned_miss).abs() < 1e-6, "{s:?}: {at}");
            for dt in [-0.5, 0.5] {
                assert!(sep(s.t_planned + dt) >= at - 1e-9, "{s:?}");
            }
            let found = truth
                .iter()
                .any(|c| c.a == s.vehicle_a && c.b == s.vehicle_b);
            if s.planned_loss {
                assert!(found, "{s:?}");
                let c = truth.iter().find(|c| c.a == s.vehicle_a).unwrap();
                assert!(
                    c.start <= s.t_planned && c.end >= s.t_planned,
                    "{c:?} {s:?}"
                );
            } else if s.geometry == Geometry::Overtake {
                // Parallel at a near miss: never inside DTHR, never converging.
                assert!(!found, "{s:?}");
            }
        }
        // Scenarios far apart: no conflict between two of them.
        assert!(truth.iter().all(|c| c.a[..4] == c.b[..4]), "{truth:?}");
        let csv = scenarios_csv(&scenarios, &truth);
        assert_eq!(csv.lines().count(), 7);
        assert!(csv.contains("head-on") && csv.contains("overtake"), "{csv}");
    }

    /// Every scenario is its own: no two take the same flight at the same instant.
    #[test]
    fn no_two_scenarios_are_the_same() {
        let flights: Vec<LoggedFlight> = (0..5)
            .map(|i| straight(&format!("f{i}"), 0.2 + 0.1 * i as f64, 30.0))
            .collect();
        let spec = PairSpec {
            count: 30,
            ..PairSpec::default()
        };
        let (_, scenarios) = pair(&flights, &spec).unwrap();
        for (i, a) in scenarios.iter().enumerate() {
            for b in &scenarios[i + 1..] {
                assert!(
                    (a.flight_a.as_str(), a.t_planned, a.planned_miss)
                        != (b.flight_a.as_str(), b.t_planned, b.planned_miss),
                    "{a:?} {b:?}"
                );
            }
        }
    }

    #[test]
    fn too_few_or_short_flights_are_refused() {
        let e = pair(&[straight("f", 0.4, 20.0)], &PairSpec::default()).unwrap_err();
        assert!(e.to_string().contains("at least two flights"), "{e}");
        let slow = [straight("f", 0.01, 20.0), straight("g", 0.01, 20.0)];
        assert!(pair(&slow, &PairSpec::default()).is_err());
    }

    /// Two vehicles meeting head-on at 1 m/s each from 10 m: violation begins when modified
    /// tau (DTHR² − r²)/(−2r) reaches TTHR = 1 s, r = 1 + √1.25 = 2.118 m, 3.94 s in.
    #[test]
    fn the_truth_begins_where_the_volume_says() {
        let mk = |id: &str, x0: f64, v: f64| LoggedFlight {
            id: id.into(),
            samples: (0..=1000)
                .map(|i| {
                    let t = i as f64 * 0.01;
                    (t, [x0 + v * t, 0.0, 1.0])
                })
                .collect(),
        };
        let log = [mk("a", 0.0, 1.0), mk("b", 10.0, -1.0)];
        let t = truth(&log, &volume(), 0.01);
        assert_eq!(t.len(), 1, "{t:?}");
        let want = (10.0 - (1.0 + 1.25f64.sqrt())) / 2.0;
        assert!(
            (t[0].start - want).abs() <= 0.011,
            "{} vs {want}",
            t[0].start
        );
        assert!(t[0].min_horizontal < 0.02, "{t:?}");
    }
}
