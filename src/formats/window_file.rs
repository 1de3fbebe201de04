//! Window files, `traj_id,step,x,y,z` (the paper's datasets): 20 rows per trajectory,
//! steps 0..9 observed, 10..19 the future.

use std::collections::BTreeMap;
use std::path::Path;

use super::{FormatError, file_err};
use crate::core::msg::Point;
use crate::core::trajectory::{Trajectory, WINDOW_POINTS};

/// Is this file a window file (`traj_id,…`) rather than a flight log? Parquet files are flight
/// logs; a CSV file is a window file when its header starts with `traj_id`.
pub fn is_window_file(path: &Path) -> Result<bool, FormatError> {
    if path.extension().is_some_and(|e| e == "parquet") {
        return Ok(false);
    }
    let text = std::fs::read_to_string(path).map_err(|e| file_err(path, e))?;
    Ok(is_window_header(text.lines().next().unwrap_or("")))
}

/// What a list of data files is: all window files, or all flight logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataKind {
    Windows,
    Flights,
}

/// The kind of every file of `paths` ([`is_window_file`]); a mix of both is an error.
pub fn data_kind<P: AsRef<Path>>(paths: &[P]) -> Result<DataKind, FormatError> {
    let kinds: Vec<bool> = paths
        .iter()
        .map(|p| is_window_file(p.as_ref()))
        .collect::<Result<_, _>>()?;
    match (kinds.iter().all(|k| *k), kinds.iter().any(|k| *k)) {
        (true, _) => Ok(DataKind::Windows),
        (false, false) => Ok(DataKind::Flights),
        (false, true) => Err(FormatError::Mixed),
    }
}

/// Does this first line of a CSV file make it a window file?
pub fn is_window_header(line: &str) -> bool {
    line.trim_start().starts_with("traj_id")
}

/// Reads a window file (`traj_id,step,x,y,z`). Strict: offline evaluation data with a hole is
/// an error naming the trajectory, not a silent skip.
pub fn read_windows(path: &Path) -> Result<Vec<Trajectory>, FormatError> {
    Ok(read_windows_with_ids(path)?
        .into_iter()
        .map(|(_, t)| t)
        .collect())
}

/// Writes trajectories as a window file (`traj_id,step,x,y,z`, ids from 0), the format
/// [`read_windows`] reads.
pub fn write_windows(path: &Path, trajs: &[Trajectory]) -> Result<(), FormatError> {
    let mut w = csv::Writer::from_path(path).map_err(|e| file_err(path, e))?;
    w.write_record(["traj_id", "step", "x", "y", "z"])
        .map_err(|e| file_err(path, e))?;
    for (id, t) in trajs.iter().enumerate() {
        for (step, p) in t.iter().enumerate() {
            w.serialize((id, step, p[0], p[1], p[2]))
                .map_err(|e| file_err(path, e))?;
        }
    }
    w.flush().map_err(|e| file_err(path, e))
}

/// Like [`read_windows`], with each trajectory's `traj_id`, in id order.
pub fn read_windows_with_ids(path: &Path) -> Result<Vec<(u64, Trajectory)>, FormatError> {
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| file_err(path, e))?;
    let header = rdr.headers().map_err(|e| file_err(path, e))?.clone();
    if header.iter().collect::<Vec<_>>() != ["traj_id", "step", "x", "y", "z"] {
        return Err(file_err(
            path,
            format!("header must be traj_id,step,x,y,z, found {header:?}"),
        ));
    }
    let mut by_id: BTreeMap<u64, [Option<Point>; WINDOW_POINTS]> = BTreeMap::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| file_err(path, e))?;
        let line = rec.position().map(|p| p.line()).unwrap_or(0);
        let bad = |why: String| file_err(path, format!("line {line}: {why}"));
        let id: u64 = rec[0].parse().map_err(|e| bad(format!("traj_id: {e}")))?;
        let step: usize = rec[1].parse().map_err(|e| bad(format!("step: {e}")))?;
        if step >= WINDOW_POINTS {
            return Err(bad(format!("step {step} out of 0..19")));
        }
        let mut p: Point = [0.0; 3];
        for k in 0..3 {
            p[k] = rec[2 + k]
                .parse()
                .map_err(|e| bad(format!("coordinate: {e}")))?;
            if !p[k].is_finite() {
                return Err(bad("non-finite coordinate".into()));
            }
        }
        let slot = &mut by_id.entry(id).or_insert([None; WINDOW_POINTS])[step];
        if slot.is_some() {
            return Err(bad(format!("trajectory {id} has step {step} twice")));
        }
        *slot = Some(p);
    }
    by_id
        .into_iter()
        .map(|(id, pts)| {
            let mut out = [[0.0; 3]; WINDOW_POINTS];
            for (k, p) in pts.iter().enumerate() {
                out[k] =
                    p.ok_or_else(|| file_err(path, format!("trajectory {id} misses step {k}")))?;
            }
            Ok((id, out))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vectors() -> serde_json::Value {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/dataset_vectors.json");
        serde_json::from_str(&std::fs::read_to_string(path).expect("vectors")).expect("JSON")
    }

    /// Window-file detection, against the vectors `models/` checks its own detection with.
    #[test]
    fn detection_matches_the_shared_vectors() {
        let v = vectors();
        let dir = tempfile::tempdir().unwrap();
        let cases = v["window_files"].as_array().expect("window_files");
        assert!(cases.len() >= 10, "{} cases", cases.len());
        for c in cases {
            let file = dir.path().join(c["file"].as_str().expect("file"));
            if let Some(text) = c["text"].as_str() {
                std::fs::write(&file, text).unwrap();
            } else if let Some(hex) = c["hex"].as_str() {
                let bytes: Vec<u8> = (0..hex.len())
                    .step_by(2)
                    .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex"))
                    .collect();
                std::fs::write(&file, bytes).unwrap();
            }
        }
        for c in cases {
            let file = dir.path().join(c["file"].as_str().expect("file"));
            let got = is_window_file(&file).ok();
            assert_eq!(got, c["window_file"].as_bool(), "{}", c["name"]);
        }
        for c in v["data_kind"].as_array().expect("data_kind") {
            let files: Vec<_> = c["files"]
                .as_array()
                .expect("files")
                .iter()
                .map(|f| dir.path().join(f.as_str().expect("name")))
                .collect();
            let got = match data_kind(&files) {
                Ok(DataKind::Windows) => "windows",
                Ok(DataKind::Flights) => "flights",
                Err(FormatError::Mixed) => "mixed",
                Err(_) => "error",
            };
            assert_eq!(got, c["kind"].as_str().expect("kind"), "{}", c["name"]);
        }
    }
}
