//! A GAN's spread calibration (`spread.json` beside its ONNX files): one gain per step that
//! scales each sample's offset from the samples' mean at that step.
//!
//! Why on the output and not the noise: the mean of the samples, the point prediction, stays
//! exactly what the generator gives, and the gain that puts a step's 90% region at 90% on the
//! calibration flights has a closed form (split-conformal: the 90% quantile, over windows, of
//! the truth's distance to the mean in units of the samples' own 90th percentile distance).
//! A noise gain would move the mean too, through the decoder's nonlinearity, and needs a search.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::core::msg::{HORIZON, Point};
use crate::core::stats::dist;
use crate::core::trajectory::Samples;

pub const FORMAT: &str = "touchdown.spread.v1";
pub const FILE: &str = "spread.json";

#[derive(Debug, thiserror::Error)]
pub enum SpreadError {
    #[error("{path}: {why}")]
    File { path: PathBuf, why: String },
}

/// Per-step coverage of the 90% region, with its standard error over flights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    pub samples: usize,
    pub windows: usize,
    pub flights: usize,
    pub per_step: Vec<f64>,
    pub se: Vec<f64>,
}

/// Coverage on one set of flights, before and after the gains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    /// What the set is, in words (e.g. "fit flights", "validation flights").
    pub set: String,
    pub data: Vec<String>,
    pub flight_ids: Vec<String>,
    pub before: Vec<Coverage>,
    pub after: Vec<Coverage>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpreadFile {
    pub format: String,
    /// Per step: the factor each sample's offset from the mean is multiplied by.
    pub gains: Vec<f64>,
    /// Samples per window the gains were fitted with.
    pub fitted_samples: usize,
    pub target: f64,
    pub seed: u64,
    /// Coverage before and after, on the fit flights and on held-out ones.
    pub checks: Vec<Check>,
}

/// The gains a generator applies to its samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Spread {
    pub gains: [f64; HORIZON],
}

impl Spread {
    pub const IDENTITY: Spread = Spread {
        gains: [1.0; HORIZON],
    };

    /// Reads `dir/spread.json`; none there means no calibration (every gain 1).
    pub fn load(dir: &Path) -> Result<Self, SpreadError> {
        let path = dir.join(FILE);
        if !path.exists() {
            return Ok(Self::IDENTITY);
        }
        let err = |why: String| SpreadError::File {
            path: path.clone(),
            why,
        };
        let text = std::fs::read_to_string(&path).map_err(|e| err(e.to_string()))?;
        let f: SpreadFile = serde_json::from_str(&text).map_err(|e| err(e.to_string()))?;
        if f.format != FORMAT {
            return Err(err(format!("format {:?}, expected {FORMAT:?}", f.format)));
        }
        let gains: [f64; HORIZON] = f
            .gains
            .as_slice()
            .try_into()
            .map_err(|_| err(format!("{} gains, expected {HORIZON}", f.gains.len())))?;
        if gains.iter().any(|g| !(g.is_finite() && *g > 0.0)) {
            return Err(err(format!("gains must be finite and > 0: {gains:?}")));
        }
        Ok(Self { gains })
    }

    pub fn is_identity(&self) -> bool {
        self.gains == [1.0; HORIZON]
    }

    /// Scales each sample's offset from the mean by the step's gain; the mean is kept as it was.
    pub fn apply(&self, s: &mut Samples) {
        if self.is_identity() {
            return;
        }
        for x in &mut s.samples {
            for ((p, m), g) in x.iter_mut().zip(&s.mean).zip(self.gains) {
                for (v, c) in p.iter_mut().zip(m) {
                    *v = c + g * (*v - c);
                }
            }
        }
    }
}

/// The 90th percentile (nearest rank) of `v`, which it sorts.
pub fn p90(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let i = ((0.9 * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    v[i]
}

/// Per step: the truth's distance to the samples' mean over the samples' own 90th percentile
/// distance to it. Below 1 at step k means the truth is inside that step's 90% region.
pub fn ratios(s: &Samples, truth: &[Point; HORIZON]) -> [f64; HORIZON] {
    std::array::from_fn(|k| {
        let mut d: Vec<f64> = s.samples.iter().map(|x| dist(&x[k], &s.mean[k])).collect();
        let q = p90(&mut d);
        let e = dist(&truth[k], &s.mean[k]);
        if q > 0.0 { e / q } else { f64::INFINITY }
    })
}

/// The gains that put each step's coverage at `target` on these windows' ratios (computed with
/// gains 1): the ⌈(n+1)·target⌉-th smallest ratio, split-conformal's finite-sample quantile.
pub fn fit_gains(ratios: &[[f64; HORIZON]], target: f64) -> [f64; HORIZON] {
    let n = ratios.len();
    std::array::from_fn(|k| {
        let mut v: Vec<f64> = ratios
            .iter()
            .map(|r| r[k])
            .filter(|r| r.is_finite())
            .collect();
        if v.is_empty() {
            return 1.0;
        }
        v.sort_by(f64::total_cmp);
        let i = (((n + 1) as f64 * target).ceil() as usize).clamp(1, v.len()) - 1;
        v[i]
    })
}

/// Coverage per step of windows labelled by flight, with the standard error of a mean of
/// clustered data (each flight's windows one cluster: neighbouring windows share most points).
pub fn coverage(flights: &[&str], ratios: &[[f64; HORIZON]], samples: usize) -> Coverage {
    use std::collections::BTreeMap;
    let n = ratios.len();
    let mut per_flight: BTreeMap<&str, (usize, [usize; HORIZON])> = BTreeMap::new();
    for (f, r) in flights.iter().zip(ratios) {
        let e = per_flight.entry(f).or_insert((0, [0; HORIZON]));
        e.0 += 1;
        for (c, v) in e.1.iter_mut().zip(r) {
            if *v < 1.0 {
                *c += 1;
            }
        }
    }
    let g = per_flight.len();
    let mut per_step = Vec::with_capacity(HORIZON);
    let mut se = Vec::with_capacity(HORIZON);
    for k in 0..HORIZON {
        let covered: usize = per_flight.values().map(|(_, c)| c[k]).sum();
        let p = covered as f64 / n.max(1) as f64;
        // Cluster-robust variance of a ratio estimator: Σ (c_f − p·n_f)² / N², times G/(G−1).
        let ss: f64 = per_flight
            .values()
            .map(|(m, c)| (c[k] as f64 - p * *m as f64).powi(2))
            .sum();
        let v = if g > 1 {
            ss / (n as f64).powi(2) * g as f64 / (g - 1) as f64
        } else {
            f64::NAN
        };
        per_step.push(p);
        se.push(v.sqrt());
    }
    Coverage {
        samples,
        windows: n,
        flights: g,
        per_step,
        se,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::trajectory::mean_of;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn gaussian_samples(rng: &mut impl rand::Rng, k: usize, sd: f64) -> Samples {
        let samples: Vec<[Point; HORIZON]> = (0..k)
            .map(|_| {
                std::array::from_fn(|_| {
                    std::array::from_fn(|_| {
                        let n: f64 = StandardNormal.sample(&mut *rng);
                        sd * n
                    })
                })
            })
            .collect();
        Samples {
            mean: mean_of(&samples),
            samples,
        }
    }

    /// Samples half as wide as the truth's spread cover far less than 90%; the fitted gains
    /// (about 2) bring fresh windows' coverage to 90%, and the mean does not move.
    #[test]
    fn fitted_gains_calibrate_fresh_windows_and_keep_the_mean() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let draw = |rng: &mut rand_chacha::ChaCha8Rng| {
            let s = gaussian_samples(rng, 200, 0.5);
            let truth: [Point; HORIZON] = std::array::from_fn(|_| {
                std::array::from_fn(|_| {
                    let n: f64 = StandardNormal.sample(&mut *rng);
                    n
                })
            });
            (s, truth)
        };
        let fit: Vec<_> = (0..2000).map(|_| draw(&mut rng)).collect();
        let r: Vec<[f64; HORIZON]> = fit.iter().map(|(s, t)| ratios(s, t)).collect();
        let flights: Vec<String> = (0..r.len()).map(|i| format!("f{}", i / 20)).collect();
        let ids: Vec<&str> = flights.iter().map(String::as_str).collect();
        let before = coverage(&ids, &r, 200);
        assert!(before.per_step.iter().all(|c| *c < 0.5), "{before:?}");
        let spread = Spread {
            gains: fit_gains(&r, 0.9),
        };
        for g in spread.gains {
            assert!((g - 2.0).abs() < 0.2, "gain {g}");
        }
        let fresh: Vec<_> = (0..2000).map(|_| draw(&mut rng)).collect();
        let mut after = Vec::new();
        for (mut s, t) in fresh {
            let mean = s.mean;
            spread.apply(&mut s);
            assert_eq!(s.mean, mean);
            let m = mean_of(&s.samples);
            assert!((m[3][1] - mean[3][1]).abs() < 1e-12);
            after.push(ratios(&s, &t));
        }
        let c = coverage(&ids, &after, 200);
        for (k, p) in c.per_step.iter().enumerate() {
            assert!(
                (p - 0.9).abs() < 4.0 * c.se[k] + 0.01,
                "step {k}: {p} ± {}",
                c.se[k]
            );
        }
    }

    #[test]
    fn standard_error_is_over_flights_not_windows() {
        // Two flights, one always covered and one never: the windows agree within a flight, so
        // the error is that of two values, not of 200.
        let r: Vec<[f64; HORIZON]> = (0..200)
            .map(|i| [if i < 100 { 0.5 } else { 2.0 }; HORIZON])
            .collect();
        let flights: Vec<&str> = (0..200).map(|i| if i < 100 { "a" } else { "b" }).collect();
        let c = coverage(&flights, &r, 20);
        assert_eq!(c.per_step[0], 0.5);
        assert!((c.se[0] - 0.5).abs() < 1e-9, "{}", c.se[0]);
    }

    #[test]
    fn a_bad_file_is_refused_with_its_path() {
        let dir = tempfile::tempdir().unwrap();
        assert!(Spread::load(dir.path()).unwrap().is_identity());
        std::fs::write(
            dir.path().join(FILE),
            r#"{"format":"touchdown.spread.v1","gains":[1,2],"fitted_samples":500,"target":0.9,"seed":0,"checks":[]}"#,
        )
        .unwrap();
        let e = Spread::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("spread.json") && e.contains("2 gains"), "{e}");
    }
}
