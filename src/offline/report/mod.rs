//! `touchdown report DIR`: per-model, per-point displacement error from the Parquet tables.
//!
//! Every prediction is joined with the positions that actually followed: the vehicle's
//! positions, in the order the sink received them, are resampled at the prediction's dt with
//! the window stage's own resampler (same `max_gap`, taken from the prediction's window), and
//! point k is compared with the grid point at `t_last + k·dt`. A prediction whose 10 future grid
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

use crate::core::msg::{HORIZON, Point, Position, Prediction, Score, Window};
use crate::core::resample::{Resampler, secs_to_ns};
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
    pub per_point: Vec<MeanStd>,
    pub ade: MeanStd,
    pub fde: MeanStd,
}

/// A predicted track beside what happened, for the plot.
#[derive(Debug, Clone)]
pub struct Example {
    pub vehicle: String,
    pub observed: [Point; HORIZON],
    pub truth: [Point; HORIZON],
    pub predicted: BTreeMap<String, [Point; HORIZON]>,
}

#[derive(Debug, Clone)]
pub struct Report {
    pub dir: PathBuf,
    pub positions: usize,
    pub windows: usize,
    pub models: Vec<ModelErrors>,
    pub examples: Vec<Example>,
    /// Discriminator scores per scored model (and `truth`), if a score table exists.
    pub scores: Vec<(String, MeanStd)>,
    /// Lost positions and windows, by sequence number.
    pub losses: Vec<losses::SeqLosses>,
}

/// Resampled truth of one vehicle at one (dt, max_gap): grid time → point.
fn resampled(positions: &[&Position], dt: f64, max_gap: f64) -> HashMap<i64, Point> {
    let mut r = Resampler::new(dt, max_gap);
    let mut out = HashMap::new();
    for p in positions {
        if let Ok(a) = r.push(p.t_ns, p.point()) {
            out.extend(a.points);
        }
    }
    out
}

/// How far a window's truth moved, the window's (seq, t_last_ns), and the truth.
type Lively = (f64, (u64, i64), [Point; HORIZON]);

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

    let mut truth_cache: HashMap<(&str, u32, i64, i64), HashMap<i64, Point>> = HashMap::new();
    let mut models: BTreeMap<String, ModelErrors> = BTreeMap::new();
    // Per vehicle, the evaluated window whose truth moved farthest: the plot's candidates.
    let mut liveliest: HashMap<&str, Lively> = HashMap::new();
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
                per_point: Vec::new(),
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
            by_vehicle
                .get(&(pr.vehicle.as_str(), w.track))
                .map(|ps| resampled(ps, pr.dt, w.max_gap))
                .unwrap_or_default()
        });
        let dt_ns = secs_to_ns(pr.dt);
        let future: Option<Vec<Point>> = (1..=HORIZON as i64)
            .map(|k| truth.get(&(pr.t_last_ns + k * dt_ns)).copied())
            .collect();
        let Some(future) = future else {
            m.incomplete += 1;
            continue;
        };
        m.evaluated += 1;
        for ((errs, p), f) in m.errors.iter_mut().zip(&pr.points).zip(&future) {
            errs.push(dist(p, f));
        }
        let moved = dist(&future[HORIZON - 1], &w.points[HORIZON - 1]);
        let best =
            liveliest
                .entry(pr.vehicle.as_str())
                .or_insert((-1.0, (0, 0), [[0.0; 3]; HORIZON]));
        if moved > best.0 {
            *best = (
                moved,
                (pr.window_seq, pr.t_last_ns),
                std::array::from_fn(|k| future[k]),
            );
        }
    }
    // Examples: the liveliest windows of the `examples` liveliest vehicles, every model on them.
    let mut picks: Vec<(&str, Lively)> = liveliest.into_iter().collect();
    picks.sort_by(|a, b| b.1.0.total_cmp(&a.1.0).then(a.0.cmp(b.0)));
    picks.truncate(examples);
    let mut example_rows: BTreeMap<(String, u64, i64), Example> = picks
        .iter()
        .filter_map(|(v, (_, (seq, t), truth))| {
            let w = window_of.get(&(*v, *seq, *t))?;
            let e = Example {
                vehicle: v.to_string(),
                observed: w.points,
                truth: *truth,
                predicted: BTreeMap::new(),
            };
            Some(((v.to_string(), *seq, *t), e))
        })
        .collect();
    for pr in &predictions {
        if let Some(e) = example_rows.get_mut(&(pr.vehicle.clone(), pr.window_seq, pr.t_last_ns)) {
            e.predicted.insert(pr.model.clone(), pr.points);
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
    Ok(Report {
        scores,
        losses,
        dir: dir.to_path_buf(),
        positions: positions.len(),
        windows: windows.len(),
        models,
        examples: example_rows.into_values().collect(),
    })
}
