//! Stage `error`: judges each prediction of one model against what really followed it, as the
//! future arrives, with the report's own resampler and join ([`crate::core::future`]): the same
//! outcome and the same per-point errors as `touchdown report` finds afterwards in Parquet.
//!
//! Inputs: `position`, `window` and one `prediction/<model>`. A prediction is joined with its
//! window by (vehicle, seq, t_last_ns), which names its track and `max_gap`; that track's
//! positions, in the order received, are resampled at the prediction's dt. Output, on
//! `error/<model>`: one [`PredictionError`] per prediction, `evaluated` once its ten points
//! have followed, `incomplete` once they never will (the track ended, a gap), `orphan` if its
//! window never came. End of input: what still waits is judged with what there is.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

use serde::Deserialize;

use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io, Recv};
use crate::core::future::{Future, TrackTruth, errors};
use crate::core::msg::{
    HORIZON, Outcome, Point, Position, Prediction, PredictionError, Window, now_ns,
};
use crate::core::resample::secs_to_ns;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorConfig {
    /// Seconds an ended track is kept for predictions still on their way to this stage.
    #[serde(default = "default_linger")]
    pub linger: f64,
    /// Tracks followed at once, at most: beyond, the least recently updated is forgotten (its
    /// waiting predictions judged with what there is, counted `track_evicted`).
    #[serde(default = "default_max_tracks")]
    pub max_tracks: usize,
    /// Predictions waiting for their window, at most: beyond, the oldest is judged `orphan`
    /// (counted `window_missing`).
    #[serde(default = "default_max_pending")]
    pub max_pending: usize,
}

fn default_linger() -> f64 {
    30.0
}
fn default_max_tracks() -> usize {
    4096
}
fn default_max_pending() -> usize {
    4096
}

impl Spec for ErrorConfig {
    fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        if !(self.linger >= 0.0 && self.linger.is_finite()) {
            out.push(format!("linger = {} must be >= 0", self.linger));
        }
        if self.max_tracks == 0 || self.max_pending == 0 {
            out.push("max_tracks and max_pending must be >= 1".into());
        }
        out
    }

    fn accepts(&self, t: &Topic) -> bool {
        matches!(
            t,
            Topic::Position | Topic::Window | Topic::Prediction { .. }
        )
    }

    fn emits(&self, t: &Topic) -> bool {
        matches!(t, Topic::Error { .. })
    }

    fn joins(&self) -> bool {
        true
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for ErrorConfig {
    const TYPE: &'static str = "error";
    const ROLE: Role = Role::Stage;
}

impl ErrorConfig {
    pub fn build(&self, cx: &BuildCx) -> Result<ErrorStage, BuildError> {
        let want = "position, window and one prediction/<model>";
        let predictions = cx
            .inputs
            .iter()
            .filter(|t| matches!(t, Topic::Prediction { .. }))
            .count();
        let has = |t: &Topic| cx.inputs.contains(t);
        if !(has(&Topic::Position) && has(&Topic::Window) && predictions == 1)
            || cx.inputs.len() != 3
        {
            return Err(BuildError::Inputs {
                type_name: cx.type_name.to_string(),
                want,
            });
        }
        Ok(ErrorStage {
            cfg: self.clone(),
            tracks: HashMap::new(),
            window_track: HashMap::new(),
            no_window: HashMap::new(),
            no_window_order: VecDeque::new(),
            current_track: HashMap::new(),
        })
    }
}

type TrackKey = (String, u32);
type WindowKey = (String, u64, i64);

/// One vehicle's track, as far as it has come.
struct Track {
    /// Every position, in the order received: a grid met for the first time is built from them.
    positions: Vec<(i64, Point)>,
    /// Per (dt, max_gap) in ns, the track on that grid.
    truths: HashMap<(i64, i64), TrackTruth>,
    /// Its windows: (seq, t_last_ns) → max_gap.
    windows: HashMap<(u64, i64), f64>,
    /// Predictions joined with a window of this track, waiting for their future.
    waiting: Vec<Prediction>,
    /// When its last position came (then nothing more will).
    ended: Option<Instant>,
    touched: Instant,
}

impl Track {
    fn new() -> Self {
        Self {
            positions: Vec::new(),
            truths: HashMap::new(),
            windows: HashMap::new(),
            waiting: Vec::new(),
            ended: None,
            touched: Instant::now(),
        }
    }

    /// The prediction's future on this track so far.
    fn future(&mut self, p: &Prediction, max_gap: f64) -> Future {
        let dt_ns = secs_to_ns(p.dt);
        let positions = &self.positions;
        let truth = self
            .truths
            .entry((dt_ns, secs_to_ns(max_gap)))
            .or_insert_with(|| {
                let mut t = TrackTruth::new(p.dt, max_gap);
                for (t_ns, pt) in positions {
                    t.push(*t_ns, *pt);
                }
                t
            });
        truth.future(p.t_last_ns, dt_ns)
    }
}

pub struct ErrorStage {
    cfg: ErrorConfig,
    tracks: HashMap<TrackKey, Track>,
    window_track: HashMap<WindowKey, u32>,
    /// Predictions whose window has not come, by that window, and in arrival order.
    no_window: HashMap<WindowKey, Vec<Prediction>>,
    no_window_order: VecDeque<WindowKey>,
    /// Each vehicle's newest track: a newer one ends the older (a reboot, a new flight).
    current_track: HashMap<String, u32>,
}

fn judged(p: &Prediction, outcome: Outcome, truth: Option<[Point; HORIZON]>) -> PredictionError {
    let (errs, diffs) = match &truth {
        Some(t) => {
            let (e, d) = errors(&p.points, t);
            (Some(e), Some(d))
        }
        None => (None, None),
    };
    PredictionError {
        site: p.site.clone(),
        vehicle: p.vehicle.clone(),
        frame: p.frame.clone(),
        model: p.model.clone(),
        model_version: p.model_version.clone(),
        window_seq: p.window_seq,
        t_last_ns: p.t_last_ns,
        dt: p.dt,
        outcome,
        errors: errs,
        diffs,
        truth,
        window_created_ns: p.window_created_ns,
        predicted_ns: p.predicted_ns,
        judged_ns: now_ns(),
    }
}

fn publish(io: &mut Io, e: &PredictionError) -> Result<(), ComponentError> {
    io.publish(&e.vehicle, e)?;
    Ok(())
}

impl ErrorStage {
    fn track(&mut self, io: &mut Io, key: TrackKey) -> Result<&mut Track, ComponentError> {
        if !self.tracks.contains_key(&key) && self.tracks.len() >= self.cfg.max_tracks {
            let oldest = self
                .tracks
                .iter()
                .min_by_key(|(_, t)| t.touched)
                .map(|(k, _)| k.clone());
            if let Some(k) = oldest {
                io.drop_msg("track_evicted", format!("{} track {}", k.0, k.1));
                self.forget(io, &k)?;
            }
        }
        let t = self.tracks.entry(key).or_insert_with(Track::new);
        t.touched = Instant::now();
        Ok(t)
    }

    /// Judges what waits on a track; `last`: nothing more will come, so pending is incomplete.
    fn settle(&mut self, io: &mut Io, key: &TrackKey, last: bool) -> Result<(), ComponentError> {
        let Some(t) = self.tracks.get_mut(key) else {
            return Ok(());
        };
        let mut out = Vec::new();
        for p in std::mem::take(&mut t.waiting) {
            let max_gap = t.windows.get(&(p.window_seq, p.t_last_ns)).copied();
            match max_gap.map(|g| t.future(&p, g)) {
                Some(Future::Known(f)) => out.push(judged(&p, Outcome::Evaluated, Some(f))),
                Some(Future::Pending) if !last => t.waiting.push(p),
                _ => out.push(judged(&p, Outcome::Incomplete, None)),
            }
        }
        for e in &out {
            publish(io, e)?;
        }
        Ok(())
    }

    /// Drops a track, judging what waits on it with what there is.
    fn forget(&mut self, io: &mut Io, key: &TrackKey) -> Result<(), ComponentError> {
        self.settle(io, key, true)?;
        if let Some(t) = self.tracks.remove(key) {
            for (seq, t_last) in t.windows.keys() {
                self.window_track.remove(&(key.0.clone(), *seq, *t_last));
            }
        }
        Ok(())
    }

    fn add_position(&mut self, io: &mut Io, p: Position) -> Result<(), ComponentError> {
        let key = (p.vehicle.clone(), p.track);
        if let Some(old) = self.current_track.insert(p.vehicle.clone(), p.track)
            && old != p.track
        {
            let old = (p.vehicle.clone(), old);
            if let Some(t) = self.tracks.get_mut(&old) {
                t.ended.get_or_insert_with(Instant::now);
            }
            self.settle(io, &old, true)?;
        }
        let t = self.track(io, key.clone())?;
        t.positions.push((p.t_ns, p.point()));
        for truth in t.truths.values_mut() {
            truth.push(p.t_ns, p.point());
        }
        if p.end_of_track {
            t.ended = Some(Instant::now());
        }
        let last = t.ended.is_some();
        if !t.waiting.is_empty() {
            self.settle(io, &key, last)?;
        }
        Ok(())
    }

    fn add_window(&mut self, io: &mut Io, w: Window) -> Result<(), ComponentError> {
        let key = (w.vehicle.clone(), w.track);
        let t = self.track(io, key.clone())?;
        t.windows.insert((w.seq, w.t_last_ns), w.max_gap);
        let wk = (w.vehicle.clone(), w.seq, w.t_last_ns);
        self.window_track.insert(wk.clone(), w.track);
        if let Some(ps) = self.no_window.remove(&wk) {
            for p in ps {
                self.add_prediction(io, p)?;
            }
        }
        Ok(())
    }

    fn add_prediction(&mut self, io: &mut Io, p: Prediction) -> Result<(), ComponentError> {
        let wk = (p.vehicle.clone(), p.window_seq, p.t_last_ns);
        let Some(&track) = self.window_track.get(&wk) else {
            if self.no_window_order.len() >= self.cfg.max_pending
                && let Some(old) = self.no_window_order.pop_front()
            {
                for o in self.no_window.remove(&old).unwrap_or_default() {
                    io.drop_msg(
                        "window_missing",
                        format!("{} window {} ({})", o.vehicle, o.window_seq, o.model),
                    );
                    publish(io, &judged(&o, Outcome::Orphan, None))?;
                }
            }
            if !self.no_window.contains_key(&wk) {
                self.no_window_order.push_back(wk.clone());
            }
            self.no_window.entry(wk).or_default().push(p);
            return Ok(());
        };
        let key = (p.vehicle.clone(), track);
        let t = self.track(io, key.clone())?;
        t.waiting.push(p);
        let last = t.ended.is_some();
        self.settle(io, &key, last)
    }

    /// Forgets tracks that ended more than `linger` ago.
    fn sweep(&mut self, io: &mut Io) -> Result<(), ComponentError> {
        let linger = Duration::from_secs_f64(self.cfg.linger);
        let done: Vec<TrackKey> = self
            .tracks
            .iter()
            .filter(|(_, t)| t.ended.is_some_and(|e| e.elapsed() >= linger))
            .map(|(k, _)| k.clone())
            .collect();
        for k in done {
            self.forget(io, &k)?;
        }
        Ok(())
    }
}

impl Component for ErrorStage {
    fn run(mut self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        let mut next_sweep = Instant::now() + Duration::from_secs(1);
        loop {
            match io.recv_until(next_sweep) {
                Recv::Msg(m) => match io.input_topic(m.input).cloned() {
                    Some(Topic::Position) => {
                        if let Some(p) = io.decode::<Position>(m.payload) {
                            self.add_position(io, p)?;
                        }
                    }
                    Some(Topic::Window) => {
                        if let Some(w) = io.decode::<Window>(m.payload) {
                            self.add_window(io, w)?;
                        }
                    }
                    Some(Topic::Prediction { .. }) => {
                        if let Some(p) = io.decode::<Prediction>(m.payload) {
                            self.add_prediction(io, p)?;
                        }
                    }
                    _ => {}
                },
                Recv::Timeout => {}
                Recv::End => {
                    let keys: Vec<TrackKey> = self.tracks.keys().cloned().collect();
                    for k in keys {
                        self.settle(io, &k, true)?;
                    }
                    for wk in std::mem::take(&mut self.no_window_order) {
                        for p in self.no_window.remove(&wk).unwrap_or_default() {
                            publish(io, &judged(&p, Outcome::Orphan, None))?;
                        }
                    }
                    return Ok(());
                }
            }
            if Instant::now() >= next_sweep {
                self.sweep(io)?;
                next_sweep = Instant::now() + Duration::from_secs(1);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::component::UpstreamDt;
    use crate::component::harness::{cx, drive};
    use crate::core::msg::AnyMessage;

    const MS: i64 = 1_000_000;

    fn position(i: i64, last: bool) -> Position {
        Position {
            site: "t".into(),
            vehicle: "v".into(),
            source: "src".into(),
            frame: "site-enu".into(),
            t_ns: i * 50 * MS,
            recv_ns: i,
            seq: i as u64,
            track: 0,
            end_of_track: last,
            x: i as f64 * 0.05,
            y: 1.0,
            z: 2.0,
        }
    }

    fn window(seq: u64, t_last_ms: i64) -> Window {
        Window {
            site: "t".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            dt: 0.1,
            max_gap: 0.5,
            points: [[0.0; 3]; HORIZON],
            t_last_ns: t_last_ms * MS,
            seq,
            track: 0,
            created_ns: 0,
        }
    }

    /// A prediction 0.1 ahead of the truth in x at every point.
    fn prediction(seq: u64, t_last_ms: i64) -> Prediction {
        Prediction {
            site: "t".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            model: "cv".into(),
            model_version: "cv-1".into(),
            window_seq: seq,
            t_last_ns: t_last_ms * MS,
            dt: 0.1,
            points: std::array::from_fn(|k| {
                [
                    (t_last_ms as f64 / 1000.0) + 0.1 * (k + 1) as f64 + 0.1,
                    1.0,
                    2.0,
                ]
            }),
            samples: None,
            cov: None,
            window_created_ns: 0,
            predicted_ns: 0,
        }
    }

    fn judge(order: &[usize]) -> Vec<PredictionError> {
        // 3 s of fixes at 20 Hz, the last one ending the track.
        let positions: Vec<(String, AnyMessage)> = (0..=60)
            .map(|i| ("v".into(), AnyMessage::Position(position(i, i == 60))))
            .collect();
        // Windows ending at 1.0, 1.5 and 2.5 s: the last one's future runs past the track.
        let windows: Vec<(String, AnyMessage)> = [(0, 1000), (5, 1500), (15, 2500)]
            .into_iter()
            .map(|(s, t)| ("v".into(), AnyMessage::Window(window(s, t))))
            .collect();
        // Their predictions, and one of a window that never comes.
        let predictions: Vec<(String, AnyMessage)> = [(0, 1000), (5, 1500), (15, 2500), (99, 1200)]
            .into_iter()
            .map(|(s, t)| ("v".into(), AnyMessage::Prediction(prediction(s, t))))
            .collect();
        let all = [
            (Topic::Position, positions),
            (Topic::Window, windows),
            (Topic::Prediction { model: "cv".into() }, predictions),
        ];
        let inputs: Vec<(Topic, Vec<(String, AnyMessage)>)> =
            order.iter().map(|&i| all[i].clone()).collect();
        let topics: Vec<Topic> = inputs.iter().map(|(t, _)| t.clone()).collect();
        let out = Topic::Error { model: "cv".into() };
        let cfg: ErrorConfig = toml::from_str("").unwrap();
        let stage = cfg
            .build(&cx(
                Path::new("."),
                "error",
                &topics,
                Some(&out),
                UpstreamDt::None,
            ))
            .unwrap();
        let d = drive(Box::new(stage), "t", &inputs, Some(&out), 4).unwrap();
        d.assert_ran();
        let mut got: Vec<PredictionError> = d.messages();
        got.sort_by_key(|e| e.window_seq);
        got
    }

    /// Every prediction is judged once, whatever came first (the harness feeds one input after
    /// the other): the complete futures with the distance the prediction was off, the one past
    /// the track's end incomplete, the one without a window orphan.
    #[test]
    fn judges_each_prediction_once_in_any_arrival_order() {
        let first = judge(&[0, 1, 2]);
        assert_eq!(judge(&[2, 1, 0]).len(), 4);
        for order in [[2, 1, 0], [1, 2, 0], [0, 2, 1]] {
            let got = judge(&order);
            let strip = |v: &[PredictionError]| -> Vec<(u64, Outcome, Option<[f64; HORIZON]>)> {
                v.iter()
                    .map(|e| (e.window_seq, e.outcome, e.errors))
                    .collect()
            };
            assert_eq!(strip(&got), strip(&first), "order {order:?}");
        }
        let outcomes: Vec<(u64, Outcome)> =
            first.iter().map(|e| (e.window_seq, e.outcome)).collect();
        assert_eq!(
            outcomes,
            [
                (0, Outcome::Evaluated),
                (5, Outcome::Evaluated),
                (15, Outcome::Incomplete),
                (99, Outcome::Orphan)
            ]
        );
        for e in &first[..2] {
            for (k, err) in e.errors.unwrap().iter().enumerate() {
                assert!((err - 0.1).abs() < 1e-9, "point {}: {err}", k + 1);
            }
            assert!((e.diffs.unwrap()[3][0] - 0.1).abs() < 1e-9);
            let truth = e.truth.unwrap();
            assert!((truth[0][0] - (e.t_last_ns as f64 / 1e9 + 0.1)).abs() < 1e-9);
        }
        assert!(first[2].errors.is_none() && first[3].truth.is_none());
    }

    #[test]
    fn inputs_other_than_position_window_and_one_prediction_are_refused() {
        let cfg: ErrorConfig = toml::from_str("").unwrap();
        let out = Topic::Error { model: "cv".into() };
        for inputs in [
            vec![Topic::Position, Topic::Window],
            vec![
                Topic::Position,
                Topic::Window,
                Topic::Prediction { model: "a".into() },
                Topic::Prediction { model: "b".into() },
            ],
        ] {
            let e = cfg
                .build(&cx(
                    Path::new("."),
                    "error",
                    &inputs,
                    Some(&out),
                    UpstreamDt::None,
                ))
                .err()
                .expect("refused");
            assert!(e.to_string().contains("one prediction/<model>"), "{e}");
        }
        let bad: ErrorConfig = toml::from_str("linger = -1").unwrap();
        assert_eq!(bad.problems().len(), 1);
    }
}
