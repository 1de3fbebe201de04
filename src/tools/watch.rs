//! `touchdown watch`: the wiring monitor. From any process that reaches a site's zenoh bus, it
//! shows what is arriving before any prediction is trusted: every vehicle seen (its source,
//! message rate, last position, time since its last fix, drops by reason, and which models'
//! predictions come back for it) and every component's counters (from `stats/<component>`).
//!
//! Given the pipeline's components (and the host each runs on), it also names every expected
//! component it has not heard from, or not for [`SILENT_AFTER`]: on a site spread over several
//! machines, that is the first sign of a host or link down.
//!
//! It only listens: positions and stats are decoded, predictions counted from their keys (the
//! model and vehicle are key chunks), so its callbacks are cheap.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use serde::Serialize;
use zenoh::Wait;

use crate::bus::topic::{PREFIX, stats_all};
use crate::bus::zenoh::ZenohBus;
use crate::bus::{BusConfig, BusError, Mode, Topic};
use crate::core::msg::{Accuracy, Alert, Conflict, Message, Position, Stats};

/// Rates are over this last stretch of time.
const RATE_WINDOW: Duration = Duration::from_secs(5);

/// A running component whose last stats snapshot is older than this is missing (snapshots come
/// every `bus.stats_every`, 1 s by default).
pub const SILENT_AFTER: Duration = Duration::from_secs(5);

#[derive(Debug, Default)]
struct VehicleSeen {
    source: String,
    first: Option<Instant>,
    positions: u64,
    recent: VecDeque<Instant>,
    last: Option<(Instant, Position)>,
    predictions: BTreeMap<String, (u64, Instant)>,
}

/// Everything heard so far.
#[derive(Debug, Default)]
pub struct Seen {
    vehicles: BTreeMap<String, VehicleSeen>,
    stats: BTreeMap<String, Stats>,
    /// When each component's last snapshot arrived here.
    heard: BTreeMap<String, Instant>,
    /// The pipeline's components, with the host each runs on: those not heard are missing.
    expected: BTreeMap<String, Option<String>>,
    /// The latest accuracy figure of each (model, span), from stage `accuracy`.
    accuracy: BTreeMap<(String, String), Accuracy>,
    /// The latest alerts from stage `surprise`, newest last.
    alerts: std::collections::VecDeque<Alert>,
    /// Alerts heard in all.
    alerts_heard: u64,
    /// Each (model, pair)'s latest conflict message from stage `conflict`: those not at `none`
    /// last now.
    conflicts: BTreeMap<(String, String, String), Conflict>,
    /// Samples on watched keys that did not decode.
    pub undecoded: u64,
}

/// One vehicle in a snapshot.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct VehicleView {
    pub vehicle: String,
    pub source: String,
    pub positions: u64,
    /// Positions a second over the last 5 s.
    pub rate_hz: f64,
    pub last: Option<[f64; 3]>,
    pub last_t_ns: Option<i64>,
    pub track: Option<u32>,
    pub landed: bool,
    /// Seconds since its last position arrived here.
    pub since_last_s: Option<f64>,
    /// Drops by reason, summed over every component that names the vehicle.
    pub dropped: BTreeMap<String, u64>,
    /// Model → predictions received, and seconds since the last.
    pub predictions: BTreeMap<String, PredictionsView>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct PredictionsView {
    pub count: u64,
    pub since_last_s: f64,
}

/// An expected component not heard from.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MissingView {
    pub component: String,
    pub host: Option<String>,
    /// Seconds since its last snapshot; `None`: never heard.
    pub silent_s: Option<f64>,
}

/// What `watch --once --format json` prints.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Snapshot {
    pub site: String,
    pub vehicles: Vec<VehicleView>,
    pub components: Vec<Stats>,
    /// Components of the pipeline not heard from, or silent for too long (not after they ended).
    pub missing: Vec<MissingView>,
    /// Each model's latest accuracy figures (since the run started, recent), by model then span.
    pub accuracy: Vec<Accuracy>,
    /// The latest alerts (at most [`ALERTS_KEPT`]), newest first, and how many were heard.
    pub alerts: Vec<Alert>,
    pub alerts_heard: u64,
    /// The conflicts that last now (a pair's latest message not at `none`), by model and pair.
    pub conflicts: Vec<Conflict>,
    pub undecoded: u64,
}

/// Alerts a snapshot shows.
pub const ALERTS_KEPT: usize = 10;

impl Seen {
    fn position(&mut self, p: Position, now: Instant) {
        let v = self.vehicles.entry(p.vehicle.clone()).or_default();
        v.source.clone_from(&p.source);
        v.positions += 1;
        v.first.get_or_insert(now);
        v.recent.push_back(now);
        while v
            .recent
            .front()
            .is_some_and(|t| now.duration_since(*t) > RATE_WINDOW)
        {
            v.recent.pop_front();
        }
        v.last = Some((now, p));
    }

    fn accuracy(&mut self, a: Accuracy) {
        self.accuracy.insert((a.model.clone(), a.span.clone()), a);
    }

    fn alert(&mut self, a: Alert) {
        self.alerts_heard += 1;
        self.alerts.push_back(a);
        while self.alerts.len() > ALERTS_KEPT {
            self.alerts.pop_front();
        }
    }

    fn conflict(&mut self, c: Conflict) {
        let key = (c.model.clone(), c.vehicle_a.clone(), c.vehicle_b.clone());
        self.conflicts.insert(key, c);
    }

    fn stats(&mut self, s: Stats, now: Instant) {
        self.heard.insert(s.component.clone(), now);
        self.stats.insert(s.component.clone(), s);
    }

    /// Expect these components (id → host): the snapshot names those it does not hear.
    pub fn expect(&mut self, components: BTreeMap<String, Option<String>>) {
        self.expected = components;
    }

    fn missing(&self, now: Instant) -> Vec<MissingView> {
        self.expected
            .iter()
            .filter_map(|(id, host)| {
                let silent = self.heard.get(id).map(|t| now.duration_since(*t));
                let ended = self.stats.get(id).is_some_and(|s| s.ended);
                match silent {
                    Some(d) if ended || d <= SILENT_AFTER => None,
                    _ => Some(MissingView {
                        component: id.clone(),
                        host: host.clone(),
                        silent_s: silent.map(|d| d.as_secs_f64()),
                    }),
                }
            })
            .collect()
    }

    fn prediction(&mut self, model: &str, vehicle: &str, now: Instant) {
        let v = self.vehicles.entry(vehicle.to_string()).or_default();
        let e = v.predictions.entry(model.to_string()).or_insert((0, now));
        e.0 += 1;
        e.1 = now;
    }

    /// The state as of `now`.
    pub fn snapshot(&self, site: &str, now: Instant) -> Snapshot {
        let mut vehicles: Vec<VehicleView> = self
            .vehicles
            .iter()
            .map(|(id, v)| {
                let mut dropped = BTreeMap::new();
                for s in self.stats.values() {
                    for (reason, n) in s.dropped_by_vehicle.get(id).into_iter().flatten() {
                        *dropped.entry(reason.clone()).or_insert(0) += n;
                    }
                }
                let recent = v
                    .recent
                    .iter()
                    .filter(|t| now.duration_since(**t) <= RATE_WINDOW)
                    .count();
                VehicleView {
                    vehicle: id.clone(),
                    source: v.source.clone(),
                    positions: v.positions,
                    // Over the last 5 s, or since first heard if that is shorter.
                    rate_hz: v
                        .first
                        .map(|f| now.duration_since(f).min(RATE_WINDOW).as_secs_f64())
                        .filter(|s| *s > 0.0)
                        .map_or(0.0, |s| recent as f64 / s),
                    last: v.last.as_ref().map(|(_, p)| p.point()),
                    last_t_ns: v.last.as_ref().map(|(_, p)| p.t_ns),
                    track: v.last.as_ref().map(|(_, p)| p.track),
                    landed: v.last.as_ref().is_some_and(|(_, p)| p.end_of_track),
                    since_last_s: v
                        .last
                        .as_ref()
                        .map(|(t, _)| now.duration_since(*t).as_secs_f64()),
                    dropped,
                    predictions: v
                        .predictions
                        .iter()
                        .map(|(m, (n, t))| {
                            (
                                m.clone(),
                                PredictionsView {
                                    count: *n,
                                    since_last_s: now.duration_since(*t).as_secs_f64(),
                                },
                            )
                        })
                        .collect(),
                }
            })
            .collect();
        // Vehicles known only from a component's drops (never a position through) count too.
        for s in self.stats.values() {
            for (id, reasons) in &s.dropped_by_vehicle {
                if !self.vehicles.contains_key(id) && !vehicles.iter().any(|v| &v.vehicle == id) {
                    vehicles.push(VehicleView {
                        vehicle: id.clone(),
                        source: s.component.clone(),
                        positions: 0,
                        rate_hz: 0.0,
                        last: None,
                        last_t_ns: None,
                        track: None,
                        landed: false,
                        since_last_s: None,
                        dropped: reasons.clone(),
                        predictions: BTreeMap::new(),
                    });
                }
            }
        }
        vehicles.sort_by(|a, b| a.vehicle.cmp(&b.vehicle));
        Snapshot {
            site: site.to_string(),
            vehicles,
            components: self.stats.values().cloned().collect(),
            missing: self.missing(now),
            accuracy: self.accuracy.values().cloned().collect(),
            alerts: self.alerts.iter().rev().cloned().collect(),
            alerts_heard: self.alerts_heard,
            conflicts: self
                .conflicts
                .values()
                .filter(|c| c.level != "none")
                .cloned()
                .collect(),
            undecoded: self.undecoded,
        }
    }
}

fn lock(s: &Mutex<Seen>) -> MutexGuard<'_, Seen> {
    s.lock().unwrap_or_else(|e| e.into_inner())
}

/// A live watch of one site: its subscriptions feed [`Seen`] until it is dropped.
pub struct Watch {
    bus: ZenohBus,
    site: String,
    seen: Arc<Mutex<Seen>>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Watch {
    /// Connects to `connect` (zenoh endpoints; a router or any process of the site) and starts
    /// listening. Listens on no endpoint itself.
    pub fn open(site: &str, connect: &[String], mode: Mode) -> Result<Self, BusError> {
        let cfg = BusConfig {
            mode,
            listen: Vec::new(),
            connect: connect.to_vec(),
            ..BusConfig::default()
        };
        Self::open_with(site, &cfg, BTreeMap::new())
    }

    /// Opens a session as `cfg` says (a router's client with certificates, say), expecting
    /// `expected` (component → host).
    pub fn open_with(
        site: &str,
        cfg: &BusConfig,
        expected: BTreeMap<String, Option<String>>,
    ) -> Result<Self, BusError> {
        let cfg = BusConfig {
            listen: Vec::new(),
            ..cfg.clone()
        };
        let bus = ZenohBus::open(&cfg, site)?;
        let seen = Arc::new(Mutex::new(Seen::default()));
        lock(&seen).expect(expected);
        let mut subs = Vec::new();
        let declare = |key: String, f: Box<dyn Fn(zenoh::sample::Sample) + Send + Sync>| {
            bus.session()
                .declare_subscriber(key.clone())
                .callback(f)
                .wait()
                .map_err(|e| BusError::Declare {
                    what: "watch subscriber",
                    key,
                    source: e,
                })
        };
        {
            let seen = seen.clone();
            let site = site.to_string();
            subs.push(declare(
                Topic::Position.subscription(&site),
                Box::new(move |s| {
                    if Topic::Position
                        .vehicle_of(&site, s.key_expr().as_str())
                        .is_none()
                    {
                        return; // end of stream or a probe on the topic's root
                    }
                    let now = Instant::now();
                    match Position::decode(&s.payload().to_bytes()) {
                        Ok(p) => lock(&seen).position(p, now),
                        Err(_) => lock(&seen).undecoded += 1,
                    }
                }),
            )?);
        }
        {
            let seen = seen.clone();
            let prefix = format!("{PREFIX}/{site}/prediction/");
            subs.push(declare(
                format!("{prefix}**"),
                Box::new(move |s| {
                    let key = s.key_expr().as_str();
                    if let Some((model, vehicle)) =
                        key.strip_prefix(&prefix).and_then(|r| r.split_once('/'))
                    {
                        lock(&seen).prediction(model, vehicle, Instant::now());
                    }
                }),
            )?);
        }
        {
            let seen = seen.clone();
            // One key per model (`accuracy/<model>`); its root carries end of stream only.
            subs.push(declare(
                format!("{}/*", Topic::Accuracy.root(site)),
                Box::new(move |s| match Accuracy::decode(&s.payload().to_bytes()) {
                    Ok(a) => lock(&seen).accuracy(a),
                    Err(_) => lock(&seen).undecoded += 1,
                }),
            )?);
        }
        {
            let seen = seen.clone();
            // One key per vehicle (`alert/<vehicle>`); its root carries end of stream only.
            subs.push(declare(
                format!("{}/*", Topic::Alert.root(site)),
                Box::new(move |s| match Alert::decode(&s.payload().to_bytes()) {
                    Ok(a) => lock(&seen).alert(a),
                    Err(_) => lock(&seen).undecoded += 1,
                }),
            )?);
        }
        {
            let seen = seen.clone();
            // One key per pair (`conflict/<a>/<b>`); its root carries end of stream only.
            subs.push(declare(
                format!("{}/*/*", Topic::Conflict.root(site)),
                Box::new(move |s| match Conflict::decode(&s.payload().to_bytes()) {
                    Ok(c) => lock(&seen).conflict(c),
                    Err(_) => lock(&seen).undecoded += 1,
                }),
            )?);
        }
        {
            let seen = seen.clone();
            subs.push(declare(
                stats_all(site),
                Box::new(move |s| match Stats::decode(&s.payload().to_bytes()) {
                    Ok(st) => lock(&seen).stats(st, Instant::now()),
                    Err(_) => lock(&seen).undecoded += 1,
                }),
            )?);
        }
        Ok(Self {
            bus,
            site: site.to_string(),
            seen,
            _subs: subs,
        })
    }

    pub fn snapshot(&self) -> Snapshot {
        lock(&self.seen).snapshot(&self.site, Instant::now())
    }

    pub fn close(self) {
        use crate::bus::Bus;
        drop(self._subs);
        self.bus.close();
    }
}

/// The snapshot as the text `watch` refreshes in place.
pub fn render(s: &Snapshot) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(out, "touchdown watch: site {}", s.site);
    let _ = writeln!(
        out,
        "\n{:<16} {:<10} {:>8} {:>7} {:>28} {:>6} {:>8}  {:<24} predictions",
        "vehicle", "source", "fixes", "Hz", "last (x, y, z)", "track", "since s", "dropped"
    );
    for v in &s.vehicles {
        let last = v
            .last
            .map(|p| format!("({:.2}, {:.2}, {:.2})", p[0], p[1], p[2]))
            .unwrap_or_else(|| "-".into());
        let dropped: Vec<String> = v.dropped.iter().map(|(r, n)| format!("{r}={n}")).collect();
        let preds: Vec<String> = v
            .predictions
            .iter()
            .map(|(m, p)| format!("{m}={} ({:.1}s)", p.count, p.since_last_s))
            .collect();
        let _ = writeln!(
            out,
            "{:<16} {:<10} {:>8} {:>7.1} {:>28} {:>6} {:>8}  {:<24} {}",
            v.vehicle,
            v.source,
            v.positions,
            v.rate_hz,
            last,
            v.track.map(|t| t.to_string()).unwrap_or_else(|| "-".into())
                + if v.landed { " (landed)" } else { "" },
            v.since_last_s
                .map(|t| format!("{t:.1}"))
                .unwrap_or_else(|| "-".into()),
            if dropped.is_empty() {
                "-".into()
            } else {
                dropped.join(" ")
            },
            if preds.is_empty() {
                "none".into()
            } else {
                preds.join(" ")
            },
        );
    }
    let _ = writeln!(
        out,
        "\n{:<12} {:<10} {:<10} {:>10} {:>10} {:>11} {:>8}  dropped",
        "component", "host", "type", "received", "sent", "queue", "lag s"
    );
    for c in &s.components {
        let dropped: Vec<String> = c.dropped.iter().map(|(r, n)| format!("{r}={n}")).collect();
        let _ = writeln!(
            out,
            "{:<12} {:<10} {:<10} {:>10} {:>10} {:>11} {:>8.3}  {}{}",
            c.component,
            c.host.as_deref().unwrap_or("-"),
            c.type_name,
            c.received,
            c.sent,
            format!("{}/{}", c.queue, c.queue_capacity),
            c.lag_s,
            if dropped.is_empty() {
                "-".into()
            } else {
                dropped.join(" ")
            },
            if c.ended { "  (ended)" } else { "" },
        );
    }
    if !s.accuracy.is_empty() {
        let _ = writeln!(
            out,
            "\n{:<12} {:<12} {:>9} {:>10} {:>11} {:>12} {:>12}",
            "model", "span", "seconds", "evaluated", "incomplete", "ADE", "point 10"
        );
        for a in &s.accuracy {
            let num = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
            let _ = writeln!(
                out,
                "{:<12} {:<12} {:>9.0} {:>10} {:>11} {:>12} {:>12}",
                a.model,
                a.span,
                a.seconds,
                a.evaluated,
                a.incomplete + a.orphan,
                num(a.ade),
                num(a.per_point.map(|p| p[p.len() - 1])),
            );
        }
    }
    if !s.alerts.is_empty() {
        let _ = writeln!(
            out,
            "\n{} alerts; the latest:\n{:<16} {:<8} {:>10} {:>14} {:>10} {:>12}",
            s.alerts_heard, "vehicle", "model", "window", "score", "p", "future ends"
        );
        for a in &s.alerts {
            let ends = a.t_last_ns as f64 / 1e9 + 10.0 * a.dt;
            let _ = writeln!(
                out,
                "{:<16} {:<8} {:>10} {:>14} {:>10.4} {:>11.2}s",
                a.vehicle, a.model, a.window_seq, a.score, a.p_value, ends
            );
        }
    }
    if !s.conflicts.is_empty() {
        let _ = writeln!(
            out,
            "\n{} conflicts now:\n{:<16} {:<16} {:<8} {:<10} {:>11} {:>14}",
            s.conflicts.len(),
            "vehicle a",
            "vehicle b",
            "model",
            "level",
            "probability",
            "violation at"
        );
        for c in &s.conflicts {
            let at = c
                .t_violation_ns
                .map(|t| format!("{:.2}s", t as f64 / 1e9))
                .unwrap_or_else(|| "-".into());
            let _ = writeln!(
                out,
                "{:<16} {:<16} {:<8} {:<10} {:>11.3} {:>14}",
                c.vehicle_a, c.vehicle_b, c.model, c.level, c.probability, at
            );
        }
    }
    for m in &s.missing {
        let _ = writeln!(
            out,
            "MISSING {:<12} on {:<10} {}",
            m.component,
            m.host.as_deref().unwrap_or("-"),
            m.silent_s
                .map(|t| format!("silent for {t:.1} s"))
                .unwrap_or_else(|| "never heard".into())
        );
    }
    if s.undecoded > 0 {
        let _ = writeln!(out, "\n{} samples did not decode", s.undecoded);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pos(vehicle: &str, t: i64) -> Position {
        Position {
            site: "s".into(),
            vehicle: vehicle.into(),
            source: "mav".into(),
            frame: "site-enu".into(),
            t_ns: t,
            recv_ns: 0,
            seq: 0,
            track: 0,
            end_of_track: false,
            x: 1.0,
            y: 2.0,
            z: 3.0,
        }
    }

    #[test]
    fn a_snapshot_joins_positions_predictions_and_drops_per_vehicle() {
        let mut seen = Seen::default();
        let t0 = Instant::now();
        for i in 0..10 {
            seen.position(pos("a", i), t0 + Duration::from_millis(100 * i as u64));
        }
        seen.prediction("cv", "a", t0);
        seen.expect(
            [
                ("mav".to_string(), Some("pad".to_string())),
                ("gan".to_string(), Some("edge".to_string())),
            ]
            .into(),
        );
        seen.stats(
            Stats {
                site: "s".into(),
                component: "mav".into(),
                type_name: "mavlink".into(),
                received: 0,
                sent: 10,
                dropped: [("jump".to_string(), 2)].into(),
                dropped_by_vehicle: [
                    ("a".to_string(), [("jump".to_string(), 2)].into()),
                    (
                        "ghost".to_string(),
                        [("rate_limited".to_string(), 7)].into(),
                    ),
                ]
                .into(),
                queue: 0,
                queue_capacity: 0,
                running_s: 1.0,
                ended: false,
                at_ns: 0,
                host: Some("pad".into()),
                lag_s: 0.5,
            },
            t0,
        );
        let figure = |span: &str, ade: f64| Accuracy {
            site: "s".into(),
            model: "gan".into(),
            span: span.into(),
            seconds: 600.0,
            predictions: 12,
            evaluated: 10,
            incomplete: 2,
            orphan: 0,
            per_point: Some([ade; 10]),
            ade: Some(ade),
            at_ns: 0,
        };
        seen.accuracy(figure("recent", 0.5));
        seen.accuracy(figure("recent", 0.0146));
        seen.accuracy(figure("since_start", 0.0201));
        for seq in 0..12 {
            seen.alert(Alert {
                site: "s".into(),
                vehicle: "uas7".into(),
                model: "gan".into(),
                model_version: "gan-demo".into(),
                window_seq: seq,
                t_last_ns: 0,
                dt: 0.1,
                score: "energy".into(),
                p_value: 0.0042,
                alpha: 0.01,
                energy: 4.0,
                energy_p: 0.0042,
                discriminator: 0.0,
                discriminator_p: 0.5,
                window_created_ns: 0,
                alerted_ns: 0,
            });
        }
        let s = seen.snapshot("s", t0 + Duration::from_secs(1));
        // The latest ten alerts, newest first, and the count of all.
        assert_eq!(s.alerts_heard, 12);
        let seqs: Vec<u64> = s.alerts.iter().map(|a| a.window_seq).collect();
        assert_eq!(seqs, (2..12).rev().collect::<Vec<_>>());
        let shown = render(&s);
        assert!(
            shown.contains("12 alerts") && shown.contains("uas7") && shown.contains("0.0042"),
            "{shown}"
        );
        // A conflict lasts until its pair's latest message is at `none`.
        let conflict = |b: &str, level: &str| Conflict {
            site: "s".into(),
            vehicle_a: "uas7".into(),
            vehicle_b: b.into(),
            model: "cv".into(),
            t_ns: 1_000_000_000,
            dt: 0.1,
            probability: 1.0,
            probability_se: 0.0,
            per_step: Some([1.0; 10]),
            t_violation_ns: Some(1_820_000_000),
            level: level.into(),
            assessed_ns: 0,
        };
        seen.conflict(conflict("uas8", "caution"));
        seen.conflict(conflict("uas9", "warning"));
        seen.conflict(conflict("uas8", "none"));
        let now = seen.snapshot("s", t0 + Duration::from_secs(1));
        assert_eq!(now.conflicts.len(), 1, "{:?}", now.conflicts);
        let shown = render(&now);
        assert!(
            shown.contains("1 conflicts now") && shown.contains("uas9") && shown.contains("1.82s"),
            "{shown}"
        );
        assert!(!shown.contains("uas8"), "{shown}");
        assert_eq!(s.vehicles.len(), 2);
        // The latest figure of each span, shown with the model's live ADE.
        assert_eq!(s.accuracy.len(), 2);
        let live = render(&s);
        assert!(
            live.contains("0.0146") && !live.contains("0.5000"),
            "{live}"
        );
        assert!(
            live.contains("since_start") && live.contains("0.0201"),
            "{live}"
        );
        let a = &s.vehicles[0];
        assert_eq!(
            (a.positions, a.last, a.last_t_ns),
            (10, Some([1.0, 2.0, 3.0]), Some(9))
        );
        assert!(
            (a.rate_hz - 10.0).abs() < 1e-9,
            "10 fixes in the 1 s since first heard"
        );
        assert_eq!(a.dropped.get("jump"), Some(&2));
        assert_eq!(a.predictions["cv"].count, 1);
        assert_eq!(s.vehicles[1].dropped.get("rate_limited"), Some(&7));
        let text = render(&s);
        assert!(
            text.contains("jump=2") && text.contains("cv=1") && text.contains("ghost"),
            "{text}"
        );
        // gan never reported; mav did, on its host, with its lag.
        assert_eq!(
            s.missing,
            [MissingView {
                component: "gan".into(),
                host: Some("edge".into()),
                silent_s: None
            }]
        );
        assert!(
            text.contains("MISSING gan") && text.contains("0.500"),
            "{text}"
        );
        // A component silent for longer than SILENT_AFTER is missing too; one that ended is not.
        let later = t0 + SILENT_AFTER + Duration::from_secs(1);
        let s = seen.snapshot("s", later);
        assert_eq!(s.missing.len(), 2, "{:?}", s.missing);
        seen.stats.get_mut("mav").unwrap().ended = true;
        let s = seen.snapshot("s", later);
        assert_eq!(s.missing.len(), 1, "{:?}", s.missing);
    }
}
