//! The well-clear volume of DAIDALUS (nasa/daidalus, the reference implementation of DO-365
//! detect-and-avoid), on relative states: `s` the position of one aircraft relative to the
//! other, `v` their relative velocity (site frame, metres and metres per second, z up).
//!
//! - horizontal (`WCV_TAUMOD::horizontal_WCV`): `|s_xy| ≤ DTHR`, or the horizontal miss distance
//!   (`Horizontal::dcpa`) is at most `DTHR` and the modified tau
//!   `(DTHR² − |s_xy|²) / (s_xy · v_xy)` (converging only) is in `[0, TTHR]`;
//! - vertical (`WCV_TCOA::vertical_WCV`): `|s_z| ≤ ZTHR`, or the time to co-altitude
//!   `−s_z / v_z` (converging only) is in `[0, TCOA]`;
//! - a violation is both at once.

use serde::Deserialize;

/// The volume's thresholds (DAIDALUS's DTHR, TTHR, ZTHR, TCOA).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WellClear {
    /// Horizontal distance threshold, m.
    pub dthr: f64,
    /// Modified-tau threshold, s.
    pub tthr: f64,
    /// Vertical distance threshold, m.
    pub zthr: f64,
    /// Time-to-co-altitude threshold, s.
    pub tcoa: f64,
}

impl WellClear {
    /// What is wrong with the thresholds, if anything.
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        for (name, v) in [
            ("dthr", self.dthr),
            ("tthr", self.tthr),
            ("zthr", self.zthr),
            ("tcoa", self.tcoa),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                out.push(format!("{name} = {v} must be a finite number >= 0"));
            }
        }
        out
    }

    /// Whether the relative state `(s, v)` violates the volume.
    pub fn violated(&self, s: [f64; 3], v: [f64; 3]) -> bool {
        self.horizontal(s, v) && self.vertical(s[2], v[2])
    }

    /// `WCV_TAUMOD::horizontal_WCV`.
    pub fn horizontal(&self, s: [f64; 3], v: [f64; 3]) -> bool {
        let (sx, sy, vx, vy) = (s[0], s[1], v[0], v[1]);
        let s2 = sx * sx + sy * sy;
        if s2.sqrt() <= self.dthr {
            return true;
        }
        if dcpa(sx, sy, vx, vy) <= self.dthr {
            let tvar = taumod(self.dthr, sx, sy, vx, vy);
            return 0.0 <= tvar && tvar <= self.tthr;
        }
        false
    }

    /// `WCV_TCOA::vertical_WCV`.
    pub fn vertical(&self, sz: f64, vz: f64) -> bool {
        if sz.abs() <= self.zthr {
            return true;
        }
        let t = time_coalt(sz, vz);
        0.0 <= t && t <= self.tcoa
    }

    /// The first time in `[0, lookahead]` (found to `step`) at which the linear projection of
    /// `(s, v)` violates the volume, or `None`.
    pub fn first_violation(
        &self,
        s: [f64; 3],
        v: [f64; 3],
        lookahead: f64,
        step: f64,
    ) -> Option<f64> {
        let n = (lookahead / step).ceil() as usize;
        (0..=n)
            .map(|i| (i as f64 * step).min(lookahead))
            .find(|&t| {
                let at = [s[0] + t * v[0], s[1] + t * v[1], s[2] + t * v[2]];
                self.violated(at, v)
            })
    }
}

/// `Horizontal::tcpa`: time of closest horizontal approach (0 without relative motion).
fn tcpa(sx: f64, sy: f64, vx: f64, vy: f64) -> f64 {
    let v2 = vx * vx + vy * vy;
    if v2 == 0.0 {
        0.0
    } else {
        -(sx * vx + sy * vy) / v2
    }
}

/// `Horizontal::dcpa`: horizontal distance at the time of closest approach.
fn dcpa(sx: f64, sy: f64, vx: f64, vy: f64) -> f64 {
    let t = tcpa(sx, sy, vx, vy);
    ((sx + t * vx).powi(2) + (sy + t * vy).powi(2)).sqrt()
}

/// `WCV_TAUMOD::horizontal_tvar`: the modified tau, or −1 when not converging.
fn taumod(dthr: f64, sx: f64, sy: f64, vx: f64, vy: f64) -> f64 {
    let sdotv = sx * vx + sy * vy;
    if sdotv < 0.0 {
        (dthr * dthr - (sx * sx + sy * sy)) / sdotv
    } else {
        -1.0
    }
}

/// `Vertical::time_coalt`: time to co-altitude, or −1 when not converging.
fn time_coalt(sz: f64, vz: f64) -> f64 {
    if sz * vz < 0.0 { -sz / vz } else { -1.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    const WC: WellClear = WellClear {
        dthr: 10.0,
        tthr: 2.0,
        zthr: 3.0,
        tcoa: 1.0,
    };

    #[test]
    fn inside_the_cylinder_is_a_violation_thresholds_exactly_met_included() {
        assert!(WC.violated([10.0, 0.0, 3.0], [0.0; 3]));
        assert!(WC.violated([6.0, 8.0, -3.0], [0.0; 3]));
        assert!(!WC.violated([10.001, 0.0, 0.0], [0.0; 3]));
        assert!(!WC.violated([0.0, 0.0, 3.001], [0.0; 3]));
    }

    /// Head-on at 10 m/s closing from 30 m: modified tau (100 − 900) / (−300) = 2.67 s > 2 s,
    /// so not yet; from 25 m: (100 − 625) / (−250) = 2.1 s, still not; from 20 m: 1.5 s.
    #[test]
    fn head_on_enters_when_its_modified_tau_reaches_tthr() {
        let v = [-10.0, 0.0, 0.0];
        assert!(!WC.horizontal([30.0, 0.0, 0.0], v));
        assert!(!WC.horizontal([25.0, 0.0, 0.0], v));
        assert!(WC.horizontal([20.0, 0.0, 0.0], v));
        // Exactly TTHR: (100 − s²)/(−10 s) = 2 → s² − 20 s − 100 = 0 → s = 10 + √200.
        let s = 10.0 + 200f64.sqrt();
        let tvar = taumod(10.0, s, 0.0, -10.0, 0.0);
        assert!((tvar - 2.0).abs() < 1e-12, "{tvar}");
        assert!(WC.horizontal([s - 1e-9, 0.0, 0.0], v));
        // The projection's first violation: when the range reaches 10 + √200 m, 0.59 s on,
        // found to the 0.01-s step.
        let t = WC
            .first_violation([30.0, 0.0, 0.0], v, 5.0, 0.01)
            .expect("a violation within 5 s");
        assert!((t - (30.0 - s) / 10.0).abs() <= 0.011, "{t}");
    }

    /// Diverging and parallel traffic never violates outside the cylinder.
    #[test]
    fn diverging_and_parallel_tracks_do_not_violate() {
        assert!(!WC.horizontal([20.0, 0.0, 0.0], [10.0, 0.0, 0.0]));
        assert!(!WC.horizontal([0.0, 15.0, 0.0], [5.0, 0.0, 0.0]));
        assert_eq!(
            WC.first_violation([0.0, 15.0, 0.0], [5.0, 0.0, 0.0], 10.0, 0.01),
            None
        );
    }

    /// Crossing with a miss distance: dcpa 12 m > DTHR never violates; 8 m does once tau is met.
    #[test]
    fn crossing_violates_only_with_a_small_enough_miss_distance() {
        let v = [-10.0, 0.0, 0.0];
        assert!(!WC.horizontal([15.0, 12.0, 0.0], v));
        assert_eq!(WC.first_violation([40.0, 12.0, 0.0], v, 10.0, 0.01), None);
        assert!(
            WC.first_violation([40.0, 8.0, 0.0], v, 10.0, 0.01)
                .is_some()
        );
        assert!(dcpa(40.0, 8.0, -10.0, 0.0) - 8.0 < 1e-12);
    }

    /// Vertical only: above the cylinder, a descent reaching co-altitude within TCOA violates.
    #[test]
    fn vertical_converging_within_tcoa_violates() {
        assert!(!WC.vertical(5.0, 0.0));
        assert!(WC.vertical(5.0, -6.0)); // co-altitude in 0.83 s ≤ 1 s
        assert!(!WC.vertical(5.0, -4.0)); // 1.25 s
        assert!(!WC.vertical(5.0, 6.0)); // diverging
        assert!(WC.violated([0.0, 0.0, 5.0], [0.0, 0.0, -6.0]));
        assert!(!WC.violated([0.0, 0.0, 5.0], [0.0, 0.0, -4.0]));
    }

    #[test]
    fn bad_thresholds_are_named() {
        let bad = WellClear {
            dthr: -1.0,
            tthr: f64::NAN,
            ..WC
        };
        let p = bad.problems().join("; ");
        assert!(p.contains("dthr = -1") && p.contains("tthr = NaN"), "{p}");
        assert!(WC.problems().is_empty());
    }
}
