//! Resampling an irregular track onto a fixed time grid.
//!
//! The grid is absolute: its points are the multiples of `dt` on the vehicle's clock, so the
//! window stage, `touchdown report` and the model-training loaders (which share this code or its
//! test vectors in `tests/fixtures/resample_vectors.json`) produce the same points from the same
//! samples. A grid point is linearly interpolated between the two samples around it. Samples
//! that are non-finite, older than or equal in time to the last accepted one are rejected; a gap
//! longer than `max_gap` is not bridged: the track restarts at the sample after it.

use crate::core::msg::Point;

/// Why a sample was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Reject {
    NonFinite,
    OutOfOrder,
    Duplicate,
}

impl Reject {
    /// Counter name, as in logs and run summaries.
    pub fn name(self) -> &'static str {
        match self {
            Reject::NonFinite => "non_finite",
            Reject::OutOfOrder => "out_of_order",
            Reject::Duplicate => "duplicate_time",
        }
    }
}

/// What one accepted sample did to the track.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Accepted {
    /// The track was restarted at this sample because of a gap longer than `max_gap`.
    pub reset: bool,
    /// New grid points `(t_ns, point)`, oldest first.
    pub points: Vec<(i64, Point)>,
}

/// Per-vehicle resampler state: the last accepted sample and the next grid time.
#[derive(Debug, Clone)]
pub struct Resampler {
    dt_ns: i64,
    max_gap_ns: i64,
    last: Option<(i64, Point)>,
    next_grid_ns: i64,
}

/// Converts seconds to integer nanoseconds, rounding.
pub fn secs_to_ns(s: f64) -> i64 {
    (s * 1e9).round() as i64
}

impl Resampler {
    /// `dt` and `max_gap` in seconds; callers validate `dt > 0`.
    pub fn new(dt: f64, max_gap: f64) -> Self {
        Self {
            dt_ns: secs_to_ns(dt).max(1),
            max_gap_ns: secs_to_ns(max_gap),
            last: None,
            next_grid_ns: 0,
        }
    }

    pub fn dt_ns(&self) -> i64 {
        self.dt_ns
    }

    /// Time of the last accepted sample.
    pub fn last_time_ns(&self) -> Option<i64> {
        self.last.map(|(t, _)| t)
    }

    /// Feeds one sample.
    pub fn push(&mut self, t_ns: i64, p: Point) -> Result<Accepted, Reject> {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(Reject::NonFinite);
        }
        let mut out = Accepted::default();
        match self.last {
            Some((t0, _)) if t_ns < t0 => return Err(Reject::OutOfOrder),
            Some((t0, _)) if t_ns == t0 => return Err(Reject::Duplicate),
            Some((t0, _)) if t_ns - t0 > self.max_gap_ns => {
                out.reset = true;
                self.last = None;
            }
            _ => {}
        }
        match self.last {
            None => {
                self.next_grid_ns = t_ns.div_euclid(self.dt_ns) * self.dt_ns;
                if self.next_grid_ns < t_ns {
                    self.next_grid_ns += self.dt_ns;
                }
                if self.next_grid_ns == t_ns {
                    out.points.push((t_ns, p));
                    self.next_grid_ns += self.dt_ns;
                }
            }
            Some((t0, p0)) => {
                let span = (t_ns - t0) as f64;
                while self.next_grid_ns <= t_ns {
                    let g = self.next_grid_ns;
                    let f = (g - t0) as f64 / span;
                    out.points.push((g, lerp(p0, p, f)));
                    self.next_grid_ns += self.dt_ns;
                }
            }
        }
        self.last = Some((t_ns, p));
        Ok(out)
    }
}

/// The point a share `f` of the way from `a` to `b`.
pub fn lerp(a: Point, b: Point, f: f64) -> Point {
    [
        a[0] + (b[0] - a[0]) * f,
        a[1] + (b[1] - a[1]) * f,
        a[2] + (b[2] - a[2]) * f,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    #[test]
    fn interpolates_on_the_absolute_grid() {
        let mut r = Resampler::new(0.1, 0.5);
        // First sample at 0.05 s: no grid point yet, the next is 0.1 s.
        assert!(r.push(50 * MS, [0.0, 0.0, 0.0]).unwrap().points.is_empty());
        // Second at 0.35 s: grid points 0.1, 0.2, 0.3 by linear interpolation.
        let a = r.push(350 * MS, [3.0, -3.0, 0.3]).unwrap();
        let ts: Vec<i64> = a.points.iter().map(|(t, _)| *t).collect();
        assert_eq!(ts, vec![100 * MS, 200 * MS, 300 * MS]);
        let p = a.points[0].1;
        assert!(
            (p[0] - 0.5).abs() < 1e-12 && (p[1] + 0.5).abs() < 1e-12 && (p[2] - 0.05).abs() < 1e-12
        );
        // A sample exactly on the grid is that grid point.
        let a = r.push(400 * MS, [4.0, 4.0, 4.0]).unwrap();
        assert_eq!(a.points, vec![(400 * MS, [4.0, 4.0, 4.0])]);
    }

    #[test]
    fn rejects_bad_samples_without_changing_state() {
        let mut r = Resampler::new(0.1, 0.5);
        r.push(100 * MS, [1.0, 1.0, 1.0]).unwrap();
        assert_eq!(r.push(90 * MS, [0.0; 3]), Err(Reject::OutOfOrder));
        assert_eq!(r.push(100 * MS, [0.0; 3]), Err(Reject::Duplicate));
        assert_eq!(
            r.push(150 * MS, [f64::NAN, 0.0, 0.0]),
            Err(Reject::NonFinite)
        );
        assert_eq!(
            r.push(160 * MS, [f64::INFINITY, 0.0, 0.0]),
            Err(Reject::NonFinite)
        );
        let a = r.push(200 * MS, [2.0, 2.0, 2.0]).unwrap();
        assert_eq!(a.points, vec![(200 * MS, [2.0, 2.0, 2.0])]);
    }

    #[test]
    fn a_long_gap_restarts_the_track() {
        let mut r = Resampler::new(0.1, 0.5);
        r.push(0, [0.0; 3]).unwrap();
        let a = r.push(600 * MS, [6.0; 3]).unwrap();
        assert!(a.reset);
        // Restarted on the sample: it is on the grid, so it is the only point; nothing bridged.
        assert_eq!(a.points, vec![(600 * MS, [6.0; 3])]);
        let a = r.push(1_000 * MS, [10.0; 3]).unwrap();
        assert!(!a.reset);
        assert_eq!(a.points.len(), 4);
    }

    #[test]
    fn negative_times_use_the_same_grid() {
        let mut r = Resampler::new(0.1, 1.0);
        r.push(-150 * MS, [0.0; 3]).unwrap();
        let a = r.push(-50 * MS, [1.0; 3]).unwrap();
        assert_eq!(a.points.len(), 1);
        assert_eq!(a.points[0].0, -100 * MS);
        assert!((a.points[0].1[0] - 0.5).abs() < 1e-12);
    }
}
