//! `touchdown report DIR`: per-model, per-point displacement error from the Parquet tables.
//!
//! Every prediction is joined with the positions that actually followed
//! ([`crate::core::future`], which stage `error` shares): the vehicle's positions, in the order
//! the sink received them, are resampled at the prediction's dt with the window stage's own
//! resampler (same `max_gap`, taken from the prediction's window), and point k is compared
//! with the grid point at `t_last + k·dt`. A prediction whose 10 future grid
//! points do not all exist (the flight ended, a gap restarted the track) is counted as
//! `incomplete`, not used; one whose window is not in the window table is counted `orphan`.
//! Windows are matched by (vehicle, seq, t_last_ns): a restarted window stage numbers from 0
//! again, but its windows end at other times. What was lost is counted by sequence numbers
//! ([`losses`]), and per model the windows it never answered.

pub mod losses;
pub mod plot;
pub mod render;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use crate::core::future::{Future, TrackTruth, errors};
use crate::core::msg::{HORIZON, Point, Position, Prediction, Score, Window};
use crate::core::resample::secs_to_ns;
use crate::core::stats::{MeanStd, dist};
use crate::formats::message_tables::{Row, TableError, read_table, table_files};

/// Errors of one model's predictions.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ModelErrors {
    pub model: String,
    pub predictions: usize,
    pub evaluated: usize,
    pub incomplete: usize,
    pub orphan: usize,
    /// Windows in the window table this model has no prediction for.
    pub unanswered: usize,
    /// Per point k = 1..10: the distance of prediction and truth, one value per evaluated prediction.
    #[serde(skip)]
    pub errors: Vec<Vec<f64>>,
    /// Per point: prediction minus truth on each axis, one value per evaluated prediction.
    #[serde(skip)]
    pub diffs: Vec<Vec<Point>>,
    pub per_point: Vec<MeanStd>,
    /// Per axis (x, y, z), as the paper's figure shows them.
    pub per_axis: Vec<AxisErrors>,
    pub ade: MeanStd,
    pub fde: MeanStd,
}

/// One axis's errors of one model: prediction minus truth, per point k = 1..10.
#[derive(Debug, Clone, serde::Serialize)]
pub struct AxisErrors {
    pub axis: &'static str,
    /// Mean signed error: a bias (the prediction runs ahead, high, …).
    pub signed: Vec<MeanStd>,
    /// Mean absolute error.
    pub absolute: Vec<MeanStd>,
}

/// The axes, in the frame's order (`site-enu`: east, north, up).
pub const AXES: [&str; 3] = ["x", "y", "z"];

/// A whole flight and, at a few moments of it, what each model predicted: for the plot.
#[derive(Debug, Clone)]
pub struct Example {
    pub vehicle: String,
    /// The vehicle's positions on that track: (seconds since its first, point).
    pub track: Vec<(f64, Point)>,
    pub moments: Vec<Moment>,
}

/// One prediction time of an example flight.
#[derive(Debug, Clone)]
pub struct Moment {
    /// The window's last point's time, seconds since the flight's first position.
    pub t_last: f64,
    pub dt: f64,
    pub truth: [Point; HORIZON],
    pub predicted: BTreeMap<String, [Point; HORIZON]>,
}

/// Prediction times shown per example flight.
const MOMENTS: usize = 3;

#[derive(Debug, Clone)]
pub struct Report {
    pub dir: PathBuf,
    pub positions: usize,
    pub windows: usize,
    pub models: Vec<ModelErrors>,
    pub examples: Vec<Example>,
    /// The unit of positions: `m` when every prediction is in `site-enu`.
    pub unit: &'static str,
    /// Discriminator scores per scored model (and `truth`), if a score table exists.
    pub scores: Vec<(String, MeanStd)>,
    /// Lost positions and windows, by sequence number.
    pub losses: Vec<losses::SeqLosses>,
}

/// An evaluated window of a vehicle: its (seq, t_last_ns), track, dt, and the truth after it.
type Judged = ((u64, i64), u32, f64, [Point; HORIZON]);

/// Computes the report over the tables in `dir`.
pub fn compute(dir: &Path, examples: usize) -> Result<Report, TableError> {
    let positions: Vec<Position> = read_table(dir)?;
    let windows: Vec<Window> = read_table(dir)?;
    let predictions: Vec<Prediction> = read_table(dir)?;

    // One truth per track: after a reboot a vehicle's time starts again.
    let mut by_vehicle: HashMap<(&str, u32), Vec<&Position>> = HashMap::new();
    for p in &positions {
        by_vehicle
            .entry((p.vehicle.as_str(), p.track))
            .or_default()
            .push(p);
    }
    // The order the window stage saw them: the order received (stable for equal stamps).
    for v in by_vehicle.values_mut() {
        v.sort_by_key(|p| (p.recv_ns, p.seq));
    }
    let window_of: HashMap<(&str, u64, i64), &Window> = windows
        .iter()
        .map(|w| ((w.vehicle.as_str(), w.seq, w.t_last_ns), w))
        .collect();

    let mut truth_cache: HashMap<(&str, u32, i64, i64), TrackTruth> = HashMap::new();
    let mut models: BTreeMap<String, ModelErrors> = BTreeMap::new();
    // Per vehicle, how far its liveliest evaluated window's truth moved, and every evaluated
    // window: the plot's candidates.
    let mut liveliest: HashMap<&str, (f64, u32)> = HashMap::new();
    let mut judged: HashMap<&str, Vec<Judged>> = HashMap::new();
    for pr in &predictions {
        let m = models
            .entry(pr.model.clone())
            .or_insert_with(|| ModelErrors {
                model: pr.model.clone(),
                predictions: 0,
                evaluated: 0,
                incomplete: 0,
                orphan: 0,
                unanswered: 0,
                errors: vec![Vec::new(); HORIZON],
                diffs: vec![Vec::new(); HORIZON],
                per_point: Vec::new(),
                per_axis: Vec::new(),
                ade: MeanStd::of(&[]),
                fde: MeanStd::of(&[]),
            });
        m.predictions += 1;
        let Some(w) = window_of.get(&(pr.vehicle.as_str(), pr.window_seq, pr.t_last_ns)) else {
            m.orphan += 1;
            continue;
        };
        let key = (
            pr.vehicle.as_str(),
            w.track,
            secs_to_ns(pr.dt),
            secs_to_ns(w.max_gap),
        );
        let truth = truth_cache.entry(key).or_insert_with(|| {
            let mut t = TrackTruth::new(pr.dt, w.max_gap);
            for p in by_vehicle
                .get(&(pr.vehicle.as_str(), w.track))
                .into_iter()
                .flatten()
            {
                t.push(p.t_ns, p.point());
            }
            t
        });
        // Every position is in: what is not known now never will be.
        let Future::Known(future) = truth.future(pr.t_last_ns, secs_to_ns(pr.dt)) else {
            m.incomplete += 1;
            continue;
        };
        m.evaluated += 1;
        let (dists, diffs) = errors(&pr.points, &future);
        for k in 0..HORIZON {
            m.errors[k].push(dists[k]);
            m.diffs[k].push(diffs[k]);
        }
        let moved = dist(&future[HORIZON - 1], &w.points[HORIZON - 1]);
        let best = liveliest
            .entry(pr.vehicle.as_str())
            .or_insert((-1.0, w.track));
        if moved > best.0 {
            *best = (moved, w.track);
        }
        judged.entry(pr.vehicle.as_str()).or_default().push((
            (pr.window_seq, pr.t_last_ns),
            w.track,
            pr.dt,
            future,
        ));
    }
    // Examples: the `examples` vehicles whose truth moved farthest, each the whole track of
    // that window, with every model's prediction at a few moments spread over it.
    let mut picks: Vec<(&str, (f64, u32))> = liveliest.into_iter().collect();
    picks.sort_by(|a, b| b.1.0.total_cmp(&a.1.0).then(a.0.cmp(b.0)));
    picks.truncate(examples);
    let mut example_list: Vec<Example> = Vec::new();
    let mut moment_of: HashMap<(&str, u64, i64), (usize, usize)> = HashMap::new();
    for (v, (_, track)) in &picks {
        let Some(ps) = by_vehicle.get(&(*v, *track)) else {
            continue;
        };
        let Some(t0) = ps.iter().map(|p| p.t_ns).min() else {
            continue;
        };
        let secs = |t: i64| (t - t0) as f64 / 1e9;
        let mut own: Vec<&Judged> = judged
            .get(v)
            .map(|j| j.iter().filter(|j| j.1 == *track).collect())
            .unwrap_or_default();
        own.sort_by_key(|j| j.0.1);
        own.dedup_by_key(|j| j.0);
        let mut moments = Vec::new();
        for i in 0..MOMENTS.min(own.len()) {
            // Evenly inside the track: at 1/4, 2/4, 3/4 of its evaluated windows.
            let j = own[(own.len() * (i + 1)) / (MOMENTS + 1)];
            if moments.iter().any(|m: &Moment| m.t_last == secs(j.0.1)) {
                continue;
            }
            moment_of.insert((*v, j.0.0, j.0.1), (example_list.len(), moments.len()));
            moments.push(Moment {
                t_last: secs(j.0.1),
                dt: j.2,
                truth: j.3,
                predicted: BTreeMap::new(),
            });
        }
        let mut track_points: Vec<(f64, Point)> =
            ps.iter().map(|p| (secs(p.t_ns), p.point())).collect();
        track_points.sort_by(|a, b| a.0.total_cmp(&b.0));
        example_list.push(Example {
            vehicle: v.to_string(),
            track: track_points,
            moments,
        });
    }
    for pr in &predictions {
        if let Some(&(e, m)) = moment_of.get(&(pr.vehicle.as_str(), pr.window_seq, pr.t_last_ns)) {
            example_list[e].moments[m]
                .predicted
                .insert(pr.model.clone(), pr.points);
        }
    }
    let mut answered: HashMap<&str, std::collections::HashSet<(&str, u64, i64)>> = HashMap::new();
    for pr in &predictions {
        if window_of.contains_key(&(pr.vehicle.as_str(), pr.window_seq, pr.t_last_ns)) {
            answered.entry(pr.model.as_str()).or_default().insert((
                pr.vehicle.as_str(),
                pr.window_seq,
                pr.t_last_ns,
            ));
        }
    }
    for m in models.values_mut() {
        m.unanswered = window_of.len() - answered.get(m.model.as_str()).map_or(0, |a| a.len());
    }
    let losses = vec![
        losses::losses(
            Position::TABLE,
            positions
                .iter()
                .map(|p| ((p.source.as_str(), p.vehicle.as_str()), p.recv_ns, p.seq)),
        ),
        losses::losses(
            Window::TABLE,
            windows
                .iter()
                .map(|w| (w.vehicle.as_str(), w.created_ns, w.seq)),
        ),
    ];
    let models = models
        .into_values()
        .map(|mut m| {
            m.per_point = m.errors.iter().map(|e| MeanStd::of(e)).collect();
            m.per_axis = AXES
                .iter()
                .enumerate()
                .map(|(a, axis)| {
                    let of = |f: fn(f64) -> f64| -> Vec<MeanStd> {
                        m.diffs
                            .iter()
                            .map(|d| MeanStd::of(&d.iter().map(|p| f(p[a])).collect::<Vec<_>>()))
                            .collect()
                    };
                    AxisErrors {
                        axis,
                        signed: of(|v| v),
                        absolute: of(f64::abs),
                    }
                })
                .collect();
            let all: Vec<f64> = (0..m.evaluated)
                .map(|i| m.errors.iter().map(|e| e[i]).sum::<f64>() / HORIZON as f64)
                .collect();
            m.ade = MeanStd::of(&all);
            m.fde = m.per_point[HORIZON - 1];
            m
        })
        .collect();
    let mut by_model: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    if !table_files(dir, Score::TABLE).is_empty() {
        for s in read_table::<Score>(dir)? {
            by_model.entry(s.model).or_default().push(s.score);
        }
    }
    let scores = by_model
        .into_iter()
        .map(|(m, v)| (m, MeanStd::of(&v)))
        .collect();
    let unit = if predictions.iter().all(|p| p.frame == "site-enu") {
        "m"
    } else {
        "frame units"
    };
    Ok(Report {
        unit,
        scores,
        losses,
        dir: dir.to_path_buf(),
        positions: positions.len(),
        windows: windows.len(),
        models,
        examples: example_list,
    })
}
