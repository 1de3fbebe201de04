//! The Parquet tables: one per message kind, their Arrow schemas and row conversions.
//!
//! | table | rows | schema file |
//! |---|---|---|
//! | `position` | every position a source published | `schemas/parquet/position.v2.json` |
//! | `window` | every window | `schemas/parquet/window.v2.json` |
//! | `prediction` | every prediction of every model | `schemas/parquet/prediction.v1.json` |
//! | `score` | every discriminator score | `schemas/parquet/score.v1.json` |
//! | `error` | every prediction judged against what followed | `schemas/parquet/error.v1.json` |
//! | `accuracy` | each model's accuracy, every few seconds | `schemas/parquet/accuracy.v1.json` |
//! | `alert` | every surprise alert | `schemas/parquet/alert.v1.json` |
//!
//! Point lists are `fixed_size_list<double>[10]` columns `x`, `y`, `z` (oldest/nearest first).
//! The schema files are checked against these definitions by a test. v2 of `position` and
//! `window` added the track columns; a v1 file (without them) reads as track 0.

use std::fs::File;
use std::path::{Path, PathBuf};

use arrow_schema::{DataType, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use thiserror::Error;

pub use crate::core::column::ColumnError;
/// The tables are declared with their message kinds (`table!` in [`crate::core::msg`]).
pub use crate::core::table::Row;

/// A table's schema as the JSON of `schemas/parquet/<table>.v<N>.json`.
pub fn schema_json(schema: &Schema) -> serde_json::Value {
    fn ty(dt: &DataType) -> serde_json::Value {
        match dt {
            DataType::FixedSizeList(f, n) => {
                serde_json::json!({"fixed_size_list": ty(f.data_type()), "size": n})
            }
            DataType::List(f) => serde_json::json!({"list": ty(f.data_type())}),
            DataType::Utf8 => "utf8".into(),
            DataType::Int64 => "int64".into(),
            DataType::UInt64 => "uint64".into(),
            DataType::Float64 => "double".into(),
            DataType::Boolean => "boolean".into(),
            other => other.to_string().into(),
        }
    }
    serde_json::Value::Array(
        schema
            .fields()
            .iter()
            .map(|f| serde_json::json!({"name": f.name(), "type": ty(f.data_type()), "nullable": f.is_nullable()}))
            .collect(),
    )
}

#[derive(Debug, Error)]
/// A table of a sink's directory that cannot be read.
pub enum TableError {
    #[error("{path}: {why}")]
    File { path: PathBuf, why: String },
    /// A file whose columns are not the table's.
    #[error("{path}: {source}")]
    Column {
        path: PathBuf,
        #[source]
        source: ColumnError,
    },
    #[error("no {table} table under {dir} (expected {dir}/{table}/date=*/*.parquet)")]
    NoTable { dir: PathBuf, table: &'static str },
}

/// Every complete `*.parquet` file of `table` under `dir`, in name order (hidden `.tmp` skipped).
pub fn table_files(dir: &Path, table: &str) -> Vec<PathBuf> {
    fn walk(d: &Path, out: &mut Vec<PathBuf>) {
        let Ok(rd) = std::fs::read_dir(d) else { return };
        for e in rd.flatten() {
            let p = e.path();
            let hidden = p
                .file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with('.'));
            if hidden {
                continue;
            }
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "parquet") {
                out.push(p);
            }
        }
    }
    let mut out = Vec::new();
    walk(&dir.join(table), &mut out);
    out.sort();
    out
}

/// Reads all rows of a table.
pub fn read_table<R: Row>(dir: &Path) -> Result<Vec<R>, TableError> {
    let files = table_files(dir, R::TABLE);
    if files.is_empty() {
        return Err(TableError::NoTable {
            dir: dir.to_path_buf(),
            table: R::TABLE,
        });
    }
    let mut rows = Vec::new();
    for path in files {
        let err = |e: &dyn std::fmt::Display| TableError::File {
            path: path.clone(),
            why: e.to_string(),
        };
        let f = File::open(&path).map_err(|e| err(&e))?;
        let reader = ParquetRecordBatchReaderBuilder::try_new(f)
            .and_then(|b| b.build())
            .map_err(|e| err(&e))?;
        for batch in reader {
            let batch = batch.map_err(|e| err(&e))?;
            rows.extend(R::from_batch(&batch).map_err(|source| TableError::Column {
                path: path.clone(),
                source,
            })?);
        }
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use arrow_array::RecordBatch;

    use super::*;
    use crate::core::column::flat_list;
    use crate::core::msg::{
        Accuracy, Alert, HORIZON, Outcome, Position, Prediction, PredictionError, Score, Window,
    };

    fn prediction(samples: bool) -> Prediction {
        Prediction {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            model: "cv".into(),
            model_version: "1".into(),
            window_seq: 4,
            t_last_ns: 5,
            dt: 0.1,
            points: std::array::from_fn(|k| [k as f64, 1.0, 2.0]),
            samples: samples.then(|| vec![std::array::from_fn(|k| [k as f64, -1.0, 0.5]); 3]),
            cov: samples.then(|| vec![[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; HORIZON]),
            window_created_ns: 6,
            predicted_ns: 7,
        }
    }

    fn round_trip<R: Row + PartialEq + std::fmt::Debug>(rows: Vec<R>) {
        assert!(!rows.is_empty());
        let b = R::to_batch(&rows).unwrap();
        assert_eq!(b.num_rows(), rows.len());
        assert_eq!(R::from_batch(&b).unwrap(), rows);
    }

    #[test]
    fn every_table_round_trips_through_arrow() {
        round_trip(vec![prediction(true), prediction(false)]);
        let judged = PredictionError {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            model: "cv".into(),
            model_version: "cv-1".into(),
            window_seq: 3,
            t_last_ns: -4,
            dt: 0.1,
            outcome: Outcome::Evaluated,
            errors: Some(std::array::from_fn(|k| k as f64 * 0.5)),
            diffs: Some(std::array::from_fn(|k| [k as f64, -1.0, 0.25])),
            truth: Some(std::array::from_fn(|k| [1.0, k as f64, 3.0])),
            window_created_ns: 5,
            predicted_ns: 6,
            judged_ns: 7,
        };
        round_trip(vec![
            judged.clone(),
            PredictionError {
                outcome: Outcome::Incomplete,
                errors: None,
                diffs: None,
                truth: None,
                ..judged
            },
        ]);
        let acc = Accuracy {
            site: "s".into(),
            model: "gan".into(),
            span: "recent".into(),
            seconds: 600.0,
            predictions: 9,
            evaluated: 7,
            incomplete: 1,
            orphan: 1,
            per_point: Some(std::array::from_fn(|k| 0.01 * k as f64)),
            ade: Some(0.045),
            at_ns: 11,
        };
        round_trip(vec![
            acc.clone(),
            Accuracy {
                per_point: None,
                ade: None,
                ..acc
            },
        ]);
        round_trip(vec![Alert {
            site: "s".into(),
            vehicle: "v".into(),
            model: "gan".into(),
            model_version: "gan-demo".into(),
            window_seq: 7,
            t_last_ns: 8,
            dt: 0.1,
            score: "energy".into(),
            p_value: 0.002,
            alpha: 0.01,
            energy: 3.5,
            energy_p: 0.002,
            discriminator: -1.25,
            discriminator_p: 0.3,
            window_created_ns: 9,
            alerted_ns: 10,
        }]);
        round_trip(
            (0..3)
                .map(|i| Position {
                    site: "s".into(),
                    vehicle: format!("v{i}"),
                    source: "replay".into(),
                    frame: "site-enu".into(),
                    t_ns: -5 + i,
                    recv_ns: 1_700_000_000_000_000_000 + i,
                    seq: i as u64,
                    track: 0,
                    end_of_track: false,
                    x: 0.25 * i as f64,
                    y: -1.5,
                    z: f64::MAX,
                })
                .collect(),
        );
        round_trip(vec![Window {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            dt: 0.1,
            max_gap: 0.5,
            points: std::array::from_fn(|k| [k as f64, -(k as f64), 1e-9]),
            t_last_ns: 900_000_000,
            seq: u64::MAX,
            track: 0,
            created_ns: 3,
        }]);
        round_trip(vec![Score {
            site: "s".into(),
            vehicle: "v".into(),
            model: "truth".into(),
            scorer: "gan-demo".into(),
            window_seq: 2,
            t_last_ns: 4,
            score: -3.75,
            window_created_ns: 5,
            scored_ns: 6,
        }]);
    }

    /// A list of the wrong length is refused naming its row and column.
    #[test]
    fn a_bad_value_names_its_row_and_column() {
        let b = Prediction::to_batch(&[prediction(true), prediction(true)]).unwrap();
        let (i, _) = b.schema().column_with_name("cov").unwrap();
        let short = flat_list(vec![Some(vec![1.0; 90]), Some(vec![1.0; 9])].into_iter());
        let mut columns = b.columns().to_vec();
        columns[i] = short;
        let bad = RecordBatch::try_new(b.schema(), columns).unwrap();
        let e = Prediction::from_batch(&bad).unwrap_err();
        assert_eq!(e.to_string(), r#"row 1: column "cov": 9 numbers, not 90"#);
    }

    /// v1 of `window` had no track column: such a file reads as track 0.
    #[test]
    fn a_v1_file_without_the_track_column_reads_as_track_zero() {
        let w = Window {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            dt: 0.1,
            max_gap: 0.5,
            seq: 3,
            track: 7,
            t_last_ns: 4,
            created_ns: 5,
            points: [[1.0, 2.0, 3.0]; HORIZON],
        };
        let b = Window::to_batch(std::slice::from_ref(&w)).unwrap();
        let mut v1 = b.clone();
        v1.remove_column(b.schema().index_of("track").unwrap());
        assert_eq!(
            Window::from_batch(&v1).unwrap(),
            vec![Window {
                track: 0,
                ..w.clone()
            }]
        );
        assert_eq!(Window::from_batch(&b).unwrap(), vec![w]);
        // A column every version has is still required.
        let mut broken = b.clone();
        broken.remove_column(b.schema().index_of("seq").unwrap());
        let e = Window::from_batch(&broken).unwrap_err();
        assert_eq!(e.to_string(), r#"no column "seq""#);
    }
}
