//! What really followed a prediction, one implementation for `touchdown report` (every position
//! at once, from Parquet) and stage `error` (positions as they arrive).
//!
//! A vehicle's positions on one track, in the order they were received, are resampled at the
//! prediction's `dt` with the window stage's own resampler and its window's `max_gap`; point k
//! of the prediction is compared with the grid point at `t_last + k·dt`. Grid points come in
//! time order, so once the grid has reached `t_last + 10·dt` a point that is missing (a gap the
//! resampler would not bridge) never comes: the prediction is incomplete for good.

use std::collections::BTreeMap;

use crate::core::msg::{HORIZON, Point, Window};
use crate::core::resample::{Resampler, secs_to_ns};

/// The truth a prediction is judged against, so far.
// Returned and matched at once, never stored: boxing the points would only add an allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Future {
    /// All ten points that followed.
    Known([Point; HORIZON]),
    /// Not all there yet; they may still come.
    Pending,
    /// They never will: the grid passed them with some missing.
    Never,
}

/// One track resampled on one grid (`dt`, `max_gap`).
#[derive(Debug, Clone)]
pub struct TrackTruth {
    resampler: Resampler,
    grid: BTreeMap<i64, Point>,
}

impl TrackTruth {
    pub fn new(dt: f64, max_gap: f64) -> Self {
        Self {
            resampler: Resampler::new(dt, max_gap),
            grid: BTreeMap::new(),
        }
    }

    /// Feeds one position, in the order received. A sample the resampler rejects (non-finite,
    /// out of order, a repeated time) adds nothing, as in the window stage.
    pub fn push(&mut self, t_ns: i64, p: Point) {
        if let Ok(a) = self.resampler.push(t_ns, p) {
            self.grid.extend(a.points);
        }
    }

    /// The ten grid points after `t_last_ns`, `dt_ns` apart.
    pub fn future(&self, t_last_ns: i64, dt_ns: i64) -> Future {
        let mut pts = [[0.0; 3]; HORIZON];
        for (k, slot) in pts.iter_mut().enumerate() {
            match self.grid.get(&(t_last_ns + (k as i64 + 1) * dt_ns)) {
                Some(p) => *slot = *p,
                None => return self.missing(t_last_ns + HORIZON as i64 * dt_ns),
            }
        }
        Future::Known(pts)
    }

    fn missing(&self, last_needed: i64) -> Future {
        match self.grid.last_key_value() {
            Some((&t, _)) if t >= last_needed => Future::Never,
            _ => Future::Pending,
        }
    }

    /// Forgets grid points before `t_ns` (no prediction still waiting needs them).
    pub fn forget_before(&mut self, t_ns: i64) {
        self.grid = self.grid.split_off(&t_ns);
    }
}

/// Whether `later`'s points are the real future of `earlier`: in a stream of windows one step
/// apart, window s+10 of the same track, ten steps later, holds exactly the ten that followed
/// window s (stages `score` and `surprise` judge with it as soon as that window exists).
pub fn holds_future_of(later: &Window, earlier: &Window) -> bool {
    later.seq == earlier.seq + HORIZON as u64
        && later.track == earlier.track
        && later.t_last_ns == earlier.t_last_ns + secs_to_ns(earlier.dt) * HORIZON as i64
}

/// Per-point distance and per-axis difference (prediction minus truth).
pub fn errors(
    predicted: &[Point; HORIZON],
    truth: &[Point; HORIZON],
) -> ([f64; HORIZON], [Point; HORIZON]) {
    let diffs: [Point; HORIZON] =
        std::array::from_fn(|k| std::array::from_fn(|a| predicted[k][a] - truth[k][a]));
    let dist = std::array::from_fn(|k| crate::core::stats::dist(&predicted[k], &truth[k]));
    (dist, diffs)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: i64 = 100_000_000;

    fn truth(times: &[i64]) -> TrackTruth {
        let mut t = TrackTruth::new(0.1, 0.5);
        for &ms in times {
            t.push(ms * 1_000_000, [ms as f64 / 1000.0, 0.0, 0.0]);
        }
        t
    }

    #[test]
    fn known_pending_and_never_are_told_apart() {
        // Fixes every 50 ms from 0 to 2 s: the grid has every 100 ms point.
        let all: Vec<i64> = (0..=40).map(|i| i * 50).collect();
        let t = truth(&all);
        let Future::Known(pts) = t.future(300 * 1_000_000, DT) else {
            panic!("complete")
        };
        assert!((pts[0][0] - 0.4).abs() < 1e-12 && (pts[9][0] - 1.3).abs() < 1e-12);
        // Needs up to 2.1 s: not there yet.
        assert_eq!(t.future(1_100 * 1_000_000, DT), Future::Pending);
        // A gap of 0.6 s (more than max_gap) between 1.0 and 1.6 s: 1.1..1.5 never come.
        let mut gappy: Vec<i64> = (0..=20).map(|i| i * 50).collect();
        gappy.extend((32..=60).map(|i| i * 50));
        let t = truth(&gappy);
        assert_eq!(t.future(500 * 1_000_000, DT), Future::Never);
        assert!(matches!(t.future(1_600 * 1_000_000, DT), Future::Known(_)));
    }

    #[test]
    fn forgetting_old_points_keeps_what_later_predictions_need() {
        let mut t = truth(&(0..=40).map(|i| i * 50).collect::<Vec<_>>());
        let before = t.future(500 * 1_000_000, DT);
        t.forget_before(600 * 1_000_000);
        assert_eq!(t.future(500 * 1_000_000, DT), before);
        assert_eq!(t.future(400 * 1_000_000, DT), Future::Never);
    }

    #[test]
    fn errors_are_distances_and_signed_differences() {
        let p = [[1.0, 2.0, 2.0]; HORIZON];
        let (d, diff) = errors(&p, &[[0.0; 3]; HORIZON]);
        assert_eq!(d, [3.0; HORIZON]);
        assert_eq!(diff[4], [1.0, 2.0, 2.0]);
    }
}
