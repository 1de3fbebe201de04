//! Training and validation trajectories, labelled by flight, and splits by flight.
//!
//! From the paper's window files (one trajectory per `traj_id`; with `windows_index.csv`, the
//! real set's windows are labelled with the raw flight they were cut from), or from raw flight
//! logs resampled at `dt` by the window stage's own [`Windower`]: every window of 10 points whose
//! next 10 grid points exist on the same track becomes a 20-point trajectory. Splits are by
//! flight, never by window: windows of one flight are near-duplicates.

use std::collections::{BTreeSet, HashMap};
use std::path::Path;
use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::data::{DataError, Trajectory, read_flights, read_windows_with_ids};
use crate::msg::{HORIZON, Position};
use crate::resample::secs_to_ns;
use crate::stages::window::{WindowConfig, Windower};

/// One trajectory and the flight it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Labelled {
    pub flight: String,
    pub traj: Trajectory,
}

/// Trajectories of a window file. With `index` (`split,traj_id,…,src_flight,…`), each is
/// labelled by its source flight; otherwise each trajectory is its own flight.
pub fn from_window_file(path: &Path, index: Option<&Path>) -> Result<Vec<Labelled>, DataError> {
    let trajs = read_windows_with_ids(path)?;
    let labels: HashMap<u64, String> = match index {
        None => HashMap::new(),
        Some(ix) => {
            let split = path
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or_default()
                .to_string();
            let err = |e: &dyn std::fmt::Display| DataError::File {
                path: ix.to_path_buf(),
                why: e.to_string(),
            };
            let mut rdr = csv::Reader::from_path(ix).map_err(|e| err(&e))?;
            let h = rdr.headers().map_err(|e| err(&e))?.clone();
            let col = |name: &str| {
                h.iter()
                    .position(|c| c == name)
                    .ok_or_else(|| err(&format!("no column {name}")))
            };
            let (cs, ci, cf) = (col("split")?, col("traj_id")?, col("src_flight")?);
            let mut m = HashMap::new();
            for r in rdr.records() {
                let r = r.map_err(|e| err(&e))?;
                if r[cs] == split {
                    m.insert(
                        r[ci].parse::<u64>().map_err(|e| err(&e))?,
                        r[cf].to_string(),
                    );
                }
            }
            m
        }
    };
    trajs
        .into_iter()
        .map(|(id, traj)| {
            let flight = match index {
                None => format!("traj-{id}"),
                Some(ix) => labels.get(&id).cloned().ok_or_else(|| DataError::File {
                    path: ix.to_path_buf(),
                    why: format!("no flight for trajectory {id} of {}", path.display()),
                })?,
            };
            Ok(Labelled { flight, traj })
        })
        .collect()
}

/// 20-point trajectories from raw flight logs, resampled at `dt` exactly as the window stage does.
pub fn from_flights(
    paths: &[&Path],
    dt: f64,
    max_gap: f64,
    exclude: &[String],
) -> Result<Vec<Labelled>, DataError> {
    let mut out = Vec::new();
    for path in paths {
        for f in read_flights(path, &[])?.flights {
            if exclude.contains(&f.id) {
                continue;
            }
            let mut w = Windower::new(WindowConfig {
                dt,
                stride: 1,
                max_gap,
                evict_after: 1e9,
                max_vehicles: 1,
                allow: Vec::new(),
            });
            let now = Instant::now();
            let mut windows = Vec::new();
            for (i, (t, p)) in f.samples.iter().enumerate() {
                let pos = Position {
                    site: String::new(),
                    vehicle: f.id.clone(),
                    source: String::new(),
                    frame: String::new(),
                    t_ns: secs_to_ns(*t),
                    recv_ns: 0,
                    seq: i as u64,
                    x: p[0],
                    y: p[1],
                    z: p[2],
                };
                // Rejected samples are rejected here exactly as live.
                if let Ok(ws) = w.push(&pos, now) {
                    windows.extend(ws);
                }
            }
            // A window and the one 10 steps later on the same track make one trajectory (a
            // restart in between would leave no window at exactly +10 dt).
            let by_t: HashMap<i64, usize> = windows
                .iter()
                .enumerate()
                .map(|(i, w)| (w.t_last_ns, i))
                .collect();
            let step = secs_to_ns(dt) * HORIZON as i64;
            for w in &windows {
                if let Some(&j) = by_t.get(&(w.t_last_ns + step)) {
                    let later = &windows[j];
                    let traj: Trajectory = std::array::from_fn(|k| {
                        if k < HORIZON {
                            w.points[k]
                        } else {
                            later.points[k - HORIZON]
                        }
                    });
                    out.push(Labelled {
                        flight: f.id.clone(),
                        traj,
                    });
                }
            }
        }
    }
    Ok(out)
}

/// Splits by flight: a seeded shuffle of the distinct flights, `val_fraction` of them (at least
/// one) for validation. Returns (train, val, validation flights).
pub fn split_by_flight(
    items: Vec<Labelled>,
    val_fraction: f64,
    seed: u64,
) -> (Vec<Labelled>, Vec<Labelled>, Vec<String>) {
    let mut flights: Vec<String> = items
        .iter()
        .map(|l| l.flight.clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    flights.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let n_val = ((flights.len() as f64 * val_fraction).round() as usize)
        .clamp(1, flights.len().saturating_sub(1).max(1));
    let val: BTreeSet<String> = flights.into_iter().take(n_val).collect();
    let (v, t): (Vec<_>, Vec<_>) = items.into_iter().partition(|l| val.contains(&l.flight));
    (t, v, val.into_iter().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_flights_make_trajectories_on_the_window_grid() {
        let ls = from_flights(&[Path::new("data/demo/flights.parquet")], 0.1, 0.5, &[]).unwrap();
        assert!(ls.len() > 1000);
        for l in ls.iter().take(50) {
            // Consecutive points are one dt apart in time, so in space no more than a Tello's
            // top speed (< 10 m/s) times dt.
            for k in 1..20 {
                assert!(crate::stats::dist(&l.traj[k], &l.traj[k - 1]) < 1.0);
            }
        }
        let (t, v, vf) = split_by_flight(ls, 0.34, 1);
        assert_eq!(vf.len(), 2);
        assert!(t.iter().all(|l| !vf.contains(&l.flight)));
        assert!(v.iter().all(|l| vf.contains(&l.flight)));
    }
}
