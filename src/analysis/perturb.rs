//! Documented, reproducible perturbations of a logged flight, for measuring surprise alerts:
//! from a time `at`, the logged positions are changed as a real event would change them.
//!
//! - `gust`: a sideways push, 1 m/s² for 0.5 s in a seeded horizontal direction, then the
//!   controller brakes at the same rate for 0.5 s: the vehicle ends 0.25 m off its track.
//! - `abort`: an aborted landing, climbing away: upward acceleration of 2 m/s² for 0.5 s, then
//!   1 m/s faster upward than the logged track (a go-around).
//! - `stuck`: the position sensor repeats its value at `at` for 2 s, then recovers.
//! - `jump`: the position sensor jumps 0.3 m in a seeded horizontal direction and stays off.

use serde::Serialize;

use crate::core::msg::Point;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    None,
    Gust,
    Abort,
    Stuck,
    Jump,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::None => "none",
            Kind::Gust => "gust",
            Kind::Abort => "abort",
            Kind::Stuck => "stuck",
            Kind::Jump => "jump",
        }
    }
}

/// One perturbation: what, from when (seconds, the log's clock), and its horizontal direction
/// (radians, for gust and jump).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Perturbation {
    pub kind: Kind,
    pub at: f64,
    pub heading: f64,
}

const GUST_ACCEL: f64 = 1.0;
const GUST_PUSH: f64 = 0.5;
const ABORT_ACCEL: f64 = 2.0;
const ABORT_RAMP: f64 = 0.5;
const STUCK_FOR: f64 = 2.0;
const JUMP: f64 = 0.3;

/// The offset of a push at `a` for `t1` seconds then braking at `a` for `t1`, `tau` after it
/// began.
fn push_then_brake(a: f64, t1: f64, tau: f64) -> f64 {
    if tau <= t1 {
        0.5 * a * tau * tau
    } else if tau <= 2.0 * t1 {
        let u = tau - t1;
        0.5 * a * t1 * t1 + a * t1 * u - 0.5 * a * u * u
    } else {
        a * t1 * t1
    }
}

/// The offset of accelerating at `a` for `t1` seconds, then keeping the speed gained.
fn ramp_then_hold(a: f64, t1: f64, tau: f64) -> f64 {
    if tau <= t1 {
        0.5 * a * tau * tau
    } else {
        0.5 * a * t1 * t1 + a * t1 * (tau - t1)
    }
}

impl Perturbation {
    /// The flight's `(t, point)` samples with the perturbation applied (times unchanged).
    pub fn apply(&self, samples: &[(f64, Point)]) -> Vec<(f64, Point)> {
        let (c, s) = (self.heading.cos(), self.heading.sin());
        let stuck_at = samples.iter().find(|(t, _)| *t >= self.at).map(|(_, p)| *p);
        samples
            .iter()
            .map(|&(t, p)| {
                let tau = t - self.at;
                if tau < 0.0 {
                    return (t, p);
                }
                let q = match self.kind {
                    Kind::None => p,
                    Kind::Gust => {
                        let d = push_then_brake(GUST_ACCEL, GUST_PUSH, tau);
                        [p[0] + c * d, p[1] + s * d, p[2]]
                    }
                    Kind::Abort => [
                        p[0],
                        p[1],
                        p[2] + ramp_then_hold(ABORT_ACCEL, ABORT_RAMP, tau),
                    ],
                    Kind::Stuck if tau < STUCK_FOR => stuck_at.unwrap_or(p),
                    Kind::Stuck => p,
                    Kind::Jump => [p[0] + c * JUMP, p[1] + s * JUMP, p[2]],
                };
                (t, q)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line() -> Vec<(f64, Point)> {
        (0..400)
            .map(|i| (i as f64 * 0.01, [0.0, 0.0, 2.0 - i as f64 * 0.002]))
            .collect()
    }

    #[test]
    fn each_perturbation_does_what_its_documentation_says() {
        let base = line();
        let at = 1.0;
        let get = |k: Kind, heading: f64, t: f64| {
            let v = Perturbation {
                kind: k,
                at,
                heading,
            }
            .apply(&base);
            let i = (t * 100.0).round() as usize;
            let (b, p) = (base[i].1, v[i].1);
            [p[0] - b[0], p[1] - b[1], p[2] - b[2]]
        };
        // Before `at`, nothing changes.
        for k in [Kind::Gust, Kind::Abort, Kind::Stuck, Kind::Jump] {
            assert_eq!(get(k, 0.3, 0.99), [0.0; 3]);
        }
        // Gust east: 0.125 m after 0.5 s, 0.25 m from 1 s on, nothing vertical.
        assert!((get(Kind::Gust, 0.0, 1.5)[0] - 0.125).abs() < 1e-9);
        assert!((get(Kind::Gust, 0.0, 3.0)[0] - 0.25).abs() < 1e-9);
        assert!(get(Kind::Gust, 0.0, 3.0)[2].abs() < 1e-12);
        // Abort: +0.25 m after 0.5 s, then 1 m/s more.
        assert!((get(Kind::Abort, 0.0, 1.5)[2] - 0.25).abs() < 1e-9);
        assert!((get(Kind::Abort, 0.0, 2.5)[2] - 1.25).abs() < 1e-9);
        // Stuck: the value at 1 s for 2 s, then the log again.
        let v = Perturbation {
            kind: Kind::Stuck,
            at,
            heading: 0.0,
        }
        .apply(&base);
        assert_eq!(v[250].1, base[100].1);
        assert_eq!(v[310].1, base[310].1);
        // Jump north: 0.3 m, and it stays.
        assert!((get(Kind::Jump, std::f64::consts::FRAC_PI_2, 3.5)[1] - 0.3).abs() < 1e-9);
        assert_eq!(get(Kind::None, 0.0, 2.0), [0.0; 3]);
    }
}
