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

use crate::core::msg::{HORIZON, Position};
use crate::core::resample::secs_to_ns;
use crate::core::trajectory::Trajectory;
use crate::formats::FormatError;
use crate::formats::flight_log::{LoggedFlight, read_flights};
use crate::formats::window_file::read_windows_with_ids;
use crate::predict::windower::{WindowConfig, Windower};

/// One trajectory and the flight it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Labelled {
    pub flight: String,
    pub traj: Trajectory,
}

/// Trajectories of a window file. With `index` (`split,traj_id,…,src_flight,…`), each is
/// labelled by its source flight; otherwise each trajectory is its own flight.
pub fn from_window_file(path: &Path, index: Option<&Path>) -> Result<Vec<Labelled>, FormatError> {
    let trajs = read_windows_with_ids(path)?;
    let labels: HashMap<u64, String> = match index {
        None => HashMap::new(),
        Some(ix) => {
            let split = path
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or_default()
                .to_string();
            let err = |e: &dyn std::fmt::Display| FormatError::File {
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
                Some(ix) => labels.get(&id).cloned().ok_or_else(|| FormatError::File {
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
) -> Result<Vec<Labelled>, FormatError> {
    let mut out = Vec::new();
    for path in paths {
        for f in read_flights(path, &[])?.flights {
            if exclude.contains(&f.id) {
                continue;
            }
            out.extend(
                trajectories_of(&f, dt, max_gap)
                    .into_iter()
                    .map(|traj| Labelled {
                        flight: f.id.clone(),
                        traj,
                    }),
            );
        }
    }
    Ok(out)
}

/// Every `stride`-th trajectory of each flight, counted per flight in the order given (a
/// flight's neighbouring windows are near-duplicates); `stride` 0 or 1 keeps all.
pub fn every_nth_of_each_flight(items: Vec<Labelled>, stride: usize) -> Vec<Labelled> {
    let mut seen: HashMap<String, usize> = HashMap::new();
    items
        .into_iter()
        .filter(|l| {
            let n = seen.entry(l.flight.clone()).or_insert(0);
            *n += 1;
            (*n - 1).is_multiple_of(stride.max(1))
        })
        .collect()
}

/// The 20-point trajectories of one flight at `dt`, exactly as the window stage sees it.
pub fn trajectories_of(f: &LoggedFlight, dt: f64, max_gap: f64) -> Vec<Trajectory> {
    timed_trajectories_of(f, dt, max_gap)
        .into_iter()
        .map(|(_, t)| t)
        .collect()
}

/// [`trajectories_of`] with each one's `t_last_ns`: the time of its 10th point, the last observed.
pub fn timed_trajectories_of(f: &LoggedFlight, dt: f64, max_gap: f64) -> Vec<(i64, Trajectory)> {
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
            track: 0,
            end_of_track: false,
            x: p[0],
            y: p[1],
            z: p[2],
        };
        // Rejected samples are rejected here exactly as live.
        if let Ok(ws) = w.push(&pos, now) {
            windows.extend(ws);
        }
    }
    // A window and the one 10 steps later on the same track make one trajectory (a restart in
    // between would leave no window at exactly +10 dt).
    let by_t: HashMap<i64, usize> = windows
        .iter()
        .enumerate()
        .map(|(i, w)| (w.t_last_ns, i))
        .collect();
    let step = secs_to_ns(dt) * HORIZON as i64;
    windows
        .iter()
        .filter_map(|w| {
            let later = &windows[*by_t.get(&(w.t_last_ns + step))?];
            Some((
                w.t_last_ns,
                std::array::from_fn(|k| {
                    if k < HORIZON {
                        w.points[k]
                    } else {
                        later.points[k - HORIZON]
                    }
                }),
            ))
        })
        .collect()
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

    /// Split by flight, against the vectors `models/` checks its own split with (Rust's shuffle
    /// is the reference; the vectors record its result).
    #[test]
    fn split_by_flight_matches_the_shared_vectors() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/dataset_vectors.json");
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).expect("vectors")).unwrap();
        let cases = v["split_by_flight"]["cases"].as_array().expect("cases");
        assert!(!cases.is_empty());
        let strings = |x: &serde_json::Value| -> Vec<String> {
            x.as_array()
                .expect("list")
                .iter()
                .map(|s| s.as_str().expect("string").to_string())
                .collect()
        };
        let indices = |x: &serde_json::Value| -> Vec<usize> {
            x.as_array()
                .expect("list")
                .iter()
                .map(|i| i.as_u64().expect("index") as usize)
                .collect()
        };
        for c in cases {
            let name = &c["name"];
            let flights = strings(&c["flights"]);
            let items: Vec<Labelled> = flights
                .iter()
                .enumerate()
                .map(|(i, f)| {
                    let mut traj = [[0.0; 3]; crate::core::trajectory::WINDOW_POINTS];
                    traj[0][0] = i as f64;
                    Labelled {
                        flight: f.clone(),
                        traj,
                    }
                })
                .collect();
            let seed = c["seed"].as_u64().expect("seed");
            let frac = c["val_fraction"].as_f64().expect("val_fraction");
            let (train, val, val_flights) = split_by_flight(items, frac, seed);
            let back = |s: &[Labelled]| -> Vec<usize> {
                s.iter().map(|l| l.traj[0][0] as usize).collect()
            };
            assert_eq!(val_flights, strings(&c["val_flights"]), "{name}");
            assert_eq!(back(&train), indices(&c["train"]), "{name}");
            assert_eq!(back(&val), indices(&c["val"]), "{name}");
            let distinct: BTreeSet<&String> = flights.iter().collect();
            let want: Vec<String> = strings(&c["distinct"]);
            assert_eq!(
                distinct.into_iter().cloned().collect::<Vec<_>>(),
                want,
                "{name}"
            );
            let n_val = c["n_val"].as_u64().expect("n_val") as usize;
            assert_eq!(val_flights.len(), n_val.min(want.len()), "{name}");
        }
    }
    use super::*;

    #[test]
    fn raw_flights_make_trajectories_on_the_window_grid() {
        let ls = from_flights(&[Path::new("data/demo/flights.parquet")], 0.1, 0.5, &[]).unwrap();
        assert!(ls.len() > 1000);
        for l in ls.iter().take(50) {
            // Consecutive points are one dt apart in time, so in space no more than a Tello's
            // top speed (< 10 m/s) times dt.
            for k in 1..20 {
                assert!(crate::core::stats::dist(&l.traj[k], &l.traj[k - 1]) < 1.0);
            }
        }
        let (t, v, vf) = split_by_flight(ls, 0.34, 1);
        assert_eq!(vf.len(), 2);
        assert!(t.iter().all(|l| !vf.contains(&l.flight)));
        assert!(v.iter().all(|l| vf.contains(&l.flight)));
    }

    /// The vectors the Python loaders (models/touchdown_models/data.py) are tested against:
    /// what this code computes, so the twins cannot drift. TOUCHDOWN_BLESS=1 rewrites them.
    #[test]
    fn python_twin_vectors_are_current() {
        use crate::core::resample::Resampler;
        let mut cases = Vec::new();
        let ms = 1_000_000i64;
        let mut add = |name: &str, dt: f64, max_gap: f64, samples: Vec<(i64, [f64; 3])>| {
            let mut r = Resampler::new(dt, max_gap);
            let mut points = Vec::new();
            let mut resets = 0;
            for (t, p) in &samples {
                if let Ok(a) = r.push(*t, *p) {
                    resets += a.reset as u32;
                    points.extend(
                        a.points
                            .iter()
                            .map(|(g, q)| serde_json::json!([*g as f64, q[0], q[1], q[2]])),
                    );
                }
            }
            let samples: Vec<_> = samples
                .iter()
                .map(|(t, p)| serde_json::json!([t, p[0], p[1], p[2]]))
                .collect();
            cases.push(serde_json::json!({"name": name, "dt": dt, "max_gap": max_gap, "samples": samples, "points": points, "resets": resets}));
        };
        add(
            "regular 100 Hz",
            0.1,
            0.5,
            (0..100)
                .map(|i| {
                    (
                        i * 10 * ms,
                        [
                            (i as f64 * 0.1).sin(),
                            i as f64 * 0.01,
                            1.0 / (1.0 + i as f64),
                        ],
                    )
                })
                .collect(),
        );
        let irregular = vec![
            (3 * ms, [0.0, 0.0, 0.0]),
            (77 * ms, [0.3, -0.1, 0.9]),
            (77 * ms, [9.0, 9.0, 9.0]),
            (60 * ms, [9.0, 9.0, 9.0]),
            (151 * ms, [f64::NAN, 0.0, 0.0]),
            (152 * ms, [0.7, 0.2, 0.85]),
            (152 * ms + 1, [0.7000001, 0.2, 0.85]),
            (640 * ms, [1.1, 0.4, 0.5]),
            (1_400 * ms, [2.0, 0.5, 0.2]),
            (1_401 * ms, [2.0, 0.5, 0.2]),
            (1_733 * ms, [2.2, 0.6, 0.1]),
        ];
        add("irregular, rejects and a gap", 0.1, 0.5, irregular);
        add(
            "negative times, dt 0.05",
            0.05,
            0.2,
            (0..30)
                .map(|i| (-500 * ms + i * 23 * ms, [i as f64, -(i as f64), 0.5]))
                .collect(),
        );
        let log = "../shared/data/real-raw/manual.csv";
        let mut f = read_flights(Path::new(log), &["manual_0".to_string()])
            .unwrap()
            .flights
            .remove(0);
        f.samples.truncate(900);
        let trajs = trajectories_of(&f, 0.1, 0.5);
        assert!(!trajs.is_empty());
        let want = serde_json::json!({
            "resampler": cases,
            "trajectories": {"log": log, "flight": "manual_0", "rows": 900, "dt": 0.1, "max_gap": 0.5, "trajectories": trajs},
        });
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/resample_vectors.json");
        if std::env::var_os("TOUCHDOWN_BLESS").is_some() {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, serde_json::to_string(&want).unwrap()).unwrap();
        }
        let have: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert!(
            have == want,
            "{} is stale: TOUCHDOWN_BLESS=1 cargo test rewrites it",
            path.display()
        );
    }
}
