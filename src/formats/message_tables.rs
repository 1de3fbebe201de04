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

use std::sync::Arc;

use arrow_array::builder::{FixedSizeListBuilder, Float64Builder, ListBuilder};
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float64Array, Int64Array, ListArray,
    RecordBatch, StringArray, UInt64Array,
};
use arrow_schema::{ArrowError, DataType, Field, Schema, SchemaRef};

use super::column::{ColumnError, optional, typed};
use super::flight_log::{f64_col, string_col};
use std::fs::File;
use std::path::{Path, PathBuf};

use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use thiserror::Error;

use crate::core::msg::{
    Accuracy, Alert, HORIZON, Outcome, Point, Position, Prediction, PredictionError, Score, Window,
};

/// A message kind stored as a Parquet table.
pub trait Row: Sized + Send + 'static {
    /// Table (directory) name.
    const TABLE: &'static str;
    /// Version of the table's schema (`schemas/parquet/<table>.v<N>.json`).
    const VERSION: u32 = 1;
    fn schema() -> SchemaRef;
    fn to_batch(rows: &[Self]) -> Result<RecordBatch, ArrowError>;
    fn from_batch(batch: &RecordBatch) -> Result<Vec<Self>, ColumnError>;
    /// Host wall-clock time of the row, ns: decides its `date=` partition.
    fn wall_ns(&self) -> i64;
}

fn utf8(name: &str) -> Field {
    Field::new(name, DataType::Utf8, false)
}
fn i64f(name: &str) -> Field {
    Field::new(name, DataType::Int64, false)
}
fn u64f(name: &str) -> Field {
    Field::new(name, DataType::UInt64, false)
}
fn boolf(name: &str) -> Field {
    Field::new(name, DataType::Boolean, false)
}
fn f64f(name: &str) -> Field {
    Field::new(name, DataType::Float64, false)
}
fn points_field(name: &str) -> Field {
    Field::new(
        name,
        DataType::FixedSizeList(
            Arc::new(Field::new("item", DataType::Float64, false)),
            HORIZON as i32,
        ),
        false,
    )
}
fn list_field(name: &str) -> Field {
    Field::new(
        name,
        DataType::List(Arc::new(Field::new("item", DataType::Float64, false))),
        true,
    )
}

fn strings<'a>(it: impl Iterator<Item = &'a str>) -> ArrayRef {
    Arc::new(StringArray::from_iter_values(it))
}
fn i64s(it: impl Iterator<Item = i64>) -> ArrayRef {
    Arc::new(Int64Array::from_iter_values(it))
}
fn u64s(it: impl Iterator<Item = u64>) -> ArrayRef {
    Arc::new(UInt64Array::from_iter_values(it))
}
fn bools(it: impl Iterator<Item = bool>) -> ArrayRef {
    Arc::new(BooleanArray::from_iter(it.map(Some)))
}
fn f64s(it: impl Iterator<Item = f64>) -> ArrayRef {
    Arc::new(Float64Array::from_iter_values(it))
}

/// One of x (0), y (1), z (2) of every row's 10 points, as a fixed-size-list column.
fn points_col<'a>(rows: impl Iterator<Item = &'a [Point; HORIZON]>, axis: usize) -> ArrayRef {
    let mut b = FixedSizeListBuilder::new(Float64Builder::new(), HORIZON as i32)
        .with_field(Arc::new(Field::new("item", DataType::Float64, false)));
    for pts in rows {
        for p in pts {
            b.values().append_value(p[axis]);
        }
        b.append(true);
    }
    Arc::new(b.finish())
}

fn read_points(batch: &RecordBatch) -> Result<Vec<[Point; HORIZON]>, ColumnError> {
    const WANT: &str = "fixed_size_list<double>[10]";
    let mut cols = Vec::new();
    for name in ["x", "y", "z"] {
        let a = typed::<FixedSizeListArray>(batch, name, WANT)?;
        let wrong = || ColumnError::Type {
            column: name.to_string(),
            want: WANT.to_string(),
        };
        if a.value_length() != HORIZON as i32 {
            return Err(wrong());
        }
        let v = a
            .values()
            .as_any()
            .downcast_ref::<Float64Array>()
            .ok_or_else(wrong)?
            .clone();
        cols.push(v);
    }
    Ok((0..batch.num_rows())
        .map(|i| std::array::from_fn(|k| std::array::from_fn(|a| cols[a].value(i * HORIZON + k))))
        .collect())
}

fn i64_col<'b>(batch: &'b RecordBatch, name: &str) -> Result<&'b Int64Array, ColumnError> {
    typed(batch, name, "int64")
}
/// A column added in a later version: `None` in a file of an earlier one.
fn optional_u64<'b>(
    batch: &'b RecordBatch,
    name: &str,
) -> Result<Option<&'b UInt64Array>, ColumnError> {
    optional(batch, name, "uint64")
}
fn optional_bool<'b>(
    batch: &'b RecordBatch,
    name: &str,
) -> Result<Option<&'b BooleanArray>, ColumnError> {
    optional(batch, name, "boolean")
}
/// A track number as stored (uint64 column), back to the message's u32.
fn track_of(col: Option<&UInt64Array>, i: usize) -> u32 {
    col.map(|c| u32::try_from(c.value(i)).unwrap_or(u32::MAX))
        .unwrap_or(0)
}
fn u64_col<'b>(batch: &'b RecordBatch, name: &str) -> Result<&'b UInt64Array, ColumnError> {
    typed(batch, name, "uint64")
}

impl Row for Position {
    const TABLE: &'static str = "position";
    const VERSION: u32 = 2;

    fn schema() -> SchemaRef {
        Arc::new(Schema::new(vec![
            utf8("site"),
            utf8("vehicle"),
            utf8("source"),
            utf8("frame"),
            i64f("t_ns"),
            i64f("recv_ns"),
            u64f("seq"),
            u64f("track"),
            boolf("end_of_track"),
            f64f("x"),
            f64f("y"),
            f64f("z"),
        ]))
    }

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, ArrowError> {
        RecordBatch::try_new(
            Self::schema(),
            vec![
                strings(rows.iter().map(|r| r.site.as_str())),
                strings(rows.iter().map(|r| r.vehicle.as_str())),
                strings(rows.iter().map(|r| r.source.as_str())),
                strings(rows.iter().map(|r| r.frame.as_str())),
                i64s(rows.iter().map(|r| r.t_ns)),
                i64s(rows.iter().map(|r| r.recv_ns)),
                u64s(rows.iter().map(|r| r.seq)),
                u64s(rows.iter().map(|r| u64::from(r.track))),
                bools(rows.iter().map(|r| r.end_of_track)),
                f64s(rows.iter().map(|r| r.x)),
                f64s(rows.iter().map(|r| r.y)),
                f64s(rows.iter().map(|r| r.z)),
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, ColumnError> {
        let (site, vehicle, source, frame) = (
            string_col(b, "site")?,
            string_col(b, "vehicle")?,
            string_col(b, "source")?,
            string_col(b, "frame")?,
        );
        let (t, recv, seq) = (
            i64_col(b, "t_ns")?,
            i64_col(b, "recv_ns")?,
            u64_col(b, "seq")?,
        );
        let (x, y, z) = (f64_col(b, "x")?, f64_col(b, "y")?, f64_col(b, "z")?);
        let (track, end) = (optional_u64(b, "track")?, optional_bool(b, "end_of_track")?);
        Ok((0..b.num_rows())
            .map(|i| Position {
                site: site.value(i).to_string(),
                vehicle: vehicle.value(i).to_string(),
                source: source.value(i).to_string(),
                frame: frame.value(i).to_string(),
                t_ns: t.value(i),
                recv_ns: recv.value(i),
                seq: seq.value(i),
                track: track_of(track, i),
                end_of_track: end.is_some_and(|e| e.value(i)),
                x: x.value(i),
                y: y.value(i),
                z: z.value(i),
            })
            .collect())
    }

    fn wall_ns(&self) -> i64 {
        self.recv_ns
    }
}

impl Row for Window {
    const TABLE: &'static str = "window";
    const VERSION: u32 = 2;

    fn schema() -> SchemaRef {
        Arc::new(Schema::new(vec![
            utf8("site"),
            utf8("vehicle"),
            utf8("frame"),
            f64f("dt"),
            f64f("max_gap"),
            u64f("seq"),
            u64f("track"),
            i64f("t_last_ns"),
            i64f("created_ns"),
            points_field("x"),
            points_field("y"),
            points_field("z"),
        ]))
    }

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, ArrowError> {
        RecordBatch::try_new(
            Self::schema(),
            vec![
                strings(rows.iter().map(|r| r.site.as_str())),
                strings(rows.iter().map(|r| r.vehicle.as_str())),
                strings(rows.iter().map(|r| r.frame.as_str())),
                f64s(rows.iter().map(|r| r.dt)),
                f64s(rows.iter().map(|r| r.max_gap)),
                u64s(rows.iter().map(|r| r.seq)),
                u64s(rows.iter().map(|r| u64::from(r.track))),
                i64s(rows.iter().map(|r| r.t_last_ns)),
                i64s(rows.iter().map(|r| r.created_ns)),
                points_col(rows.iter().map(|r| &r.points), 0),
                points_col(rows.iter().map(|r| &r.points), 1),
                points_col(rows.iter().map(|r| &r.points), 2),
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, ColumnError> {
        let (site, vehicle, frame) = (
            string_col(b, "site")?,
            string_col(b, "vehicle")?,
            string_col(b, "frame")?,
        );
        let (dt, gap, seq) = (
            f64_col(b, "dt")?,
            f64_col(b, "max_gap")?,
            u64_col(b, "seq")?,
        );
        let (t_last, created) = (i64_col(b, "t_last_ns")?, i64_col(b, "created_ns")?);
        let pts = read_points(b)?;
        let track = optional_u64(b, "track")?;
        Ok((0..b.num_rows())
            .map(|i| Window {
                site: site.value(i).to_string(),
                vehicle: vehicle.value(i).to_string(),
                frame: frame.value(i).to_string(),
                dt: dt.value(i),
                max_gap: gap.value(i),
                points: pts[i],
                t_last_ns: t_last.value(i),
                seq: seq.value(i),
                track: track_of(track, i),
                created_ns: created.value(i),
            })
            .collect())
    }

    fn wall_ns(&self) -> i64 {
        self.created_ns
    }
}

fn flat_list(rows: impl Iterator<Item = Option<Vec<f64>>>) -> ArrayRef {
    let mut b = ListBuilder::new(Float64Builder::new()).with_field(Arc::new(Field::new(
        "item",
        DataType::Float64,
        false,
    )));
    for r in rows {
        match r {
            Some(v) => {
                b.values().append_slice(&v);
                b.append(true);
            }
            None => b.append(false),
        }
    }
    Arc::new(b.finish())
}

fn read_flat_list(b: &RecordBatch, name: &str) -> Result<Vec<Option<Vec<f64>>>, ColumnError> {
    const WANT: &str = "list<double>";
    let a = typed::<ListArray>(b, name, WANT)?;
    (0..a.len())
        .map(|i| {
            if a.is_null(i) {
                return Ok(None);
            }
            let v = a.value(i);
            let f = v
                .as_any()
                .downcast_ref::<Float64Array>()
                .ok_or_else(|| ColumnError::Type {
                    column: name.to_string(),
                    want: WANT.to_string(),
                })?;
            Ok(Some(f.values().to_vec()))
        })
        .collect()
}

impl Row for Prediction {
    const TABLE: &'static str = "prediction";

    fn schema() -> SchemaRef {
        Arc::new(Schema::new(vec![
            utf8("site"),
            utf8("vehicle"),
            utf8("frame"),
            utf8("model"),
            utf8("model_version"),
            u64f("window_seq"),
            i64f("t_last_ns"),
            f64f("dt"),
            points_field("x"),
            points_field("y"),
            points_field("z"),
            // Samples flattened sample-major: [s][k][axis], 30 numbers a sample.
            list_field("samples"),
            // Per-point 3x3 covariances flattened: [k][row][col], 90 numbers.
            list_field("cov"),
            i64f("window_created_ns"),
            i64f("predicted_ns"),
        ]))
    }

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, ArrowError> {
        RecordBatch::try_new(
            Self::schema(),
            vec![
                strings(rows.iter().map(|r| r.site.as_str())),
                strings(rows.iter().map(|r| r.vehicle.as_str())),
                strings(rows.iter().map(|r| r.frame.as_str())),
                strings(rows.iter().map(|r| r.model.as_str())),
                strings(rows.iter().map(|r| r.model_version.as_str())),
                u64s(rows.iter().map(|r| r.window_seq)),
                i64s(rows.iter().map(|r| r.t_last_ns)),
                f64s(rows.iter().map(|r| r.dt)),
                points_col(rows.iter().map(|r| &r.points), 0),
                points_col(rows.iter().map(|r| &r.points), 1),
                points_col(rows.iter().map(|r| &r.points), 2),
                flat_list(rows.iter().map(|r| {
                    r.samples
                        .as_ref()
                        .map(|s| s.iter().flatten().flatten().copied().collect())
                })),
                flat_list(rows.iter().map(|r| {
                    r.cov
                        .as_ref()
                        .map(|c| c.iter().flatten().copied().collect())
                })),
                i64s(rows.iter().map(|r| r.window_created_ns)),
                i64s(rows.iter().map(|r| r.predicted_ns)),
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, ColumnError> {
        let (site, vehicle, frame) = (
            string_col(b, "site")?,
            string_col(b, "vehicle")?,
            string_col(b, "frame")?,
        );
        let (model, version) = (string_col(b, "model")?, string_col(b, "model_version")?);
        let (seq, t_last, dt) = (
            u64_col(b, "window_seq")?,
            i64_col(b, "t_last_ns")?,
            f64_col(b, "dt")?,
        );
        let (wc, pr) = (
            i64_col(b, "window_created_ns")?,
            i64_col(b, "predicted_ns")?,
        );
        let pts = read_points(b)?;
        let samples = read_flat_list(b, "samples")?;
        let cov = read_flat_list(b, "cov")?;
        let per_sample = HORIZON * 3;
        (0..b.num_rows())
            .map(|i| {
                let samples = match &samples[i] {
                    None => None,
                    Some(v) if v.len() % per_sample == 0 => Some(
                        v.chunks(per_sample)
                            .map(|s| std::array::from_fn(|k| std::array::from_fn(|a| s[k * 3 + a])))
                            .collect(),
                    ),
                    Some(v) => {
                        return Err(ColumnError::value(
                            i,
                            "samples",
                            format!("{} numbers, not a multiple of {per_sample}", v.len()),
                        ));
                    }
                };
                let cov = match &cov[i] {
                    None => None,
                    Some(v) if v.len() == HORIZON * 9 => {
                        Some(v.chunks(9).map(|c| std::array::from_fn(|j| c[j])).collect())
                    }
                    Some(v) => {
                        return Err(ColumnError::value(
                            i,
                            "cov",
                            format!("{} numbers, not {}", v.len(), HORIZON * 9),
                        ));
                    }
                };
                Ok(Prediction {
                    site: site.value(i).to_string(),
                    vehicle: vehicle.value(i).to_string(),
                    frame: frame.value(i).to_string(),
                    model: model.value(i).to_string(),
                    model_version: version.value(i).to_string(),
                    window_seq: seq.value(i),
                    t_last_ns: t_last.value(i),
                    dt: dt.value(i),
                    points: pts[i],
                    samples,
                    cov,
                    window_created_ns: wc.value(i),
                    predicted_ns: pr.value(i),
                })
            })
            .collect()
    }

    fn wall_ns(&self) -> i64 {
        self.predicted_ns
    }
}

impl Row for Score {
    const TABLE: &'static str = "score";

    fn schema() -> SchemaRef {
        Arc::new(Schema::new(vec![
            utf8("site"),
            utf8("vehicle"),
            utf8("model"),
            utf8("scorer"),
            u64f("window_seq"),
            i64f("t_last_ns"),
            f64f("score"),
            i64f("window_created_ns"),
            i64f("scored_ns"),
        ]))
    }

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, ArrowError> {
        RecordBatch::try_new(
            Self::schema(),
            vec![
                strings(rows.iter().map(|r| r.site.as_str())),
                strings(rows.iter().map(|r| r.vehicle.as_str())),
                strings(rows.iter().map(|r| r.model.as_str())),
                strings(rows.iter().map(|r| r.scorer.as_str())),
                u64s(rows.iter().map(|r| r.window_seq)),
                i64s(rows.iter().map(|r| r.t_last_ns)),
                f64s(rows.iter().map(|r| r.score)),
                i64s(rows.iter().map(|r| r.window_created_ns)),
                i64s(rows.iter().map(|r| r.scored_ns)),
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, ColumnError> {
        let (site, vehicle, model, scorer) = (
            string_col(b, "site")?,
            string_col(b, "vehicle")?,
            string_col(b, "model")?,
            string_col(b, "scorer")?,
        );
        let (seq, t_last, score) = (
            u64_col(b, "window_seq")?,
            i64_col(b, "t_last_ns")?,
            f64_col(b, "score")?,
        );
        let (wc, sc) = (i64_col(b, "window_created_ns")?, i64_col(b, "scored_ns")?);
        Ok((0..b.num_rows())
            .map(|i| Score {
                site: site.value(i).to_string(),
                vehicle: vehicle.value(i).to_string(),
                model: model.value(i).to_string(),
                scorer: scorer.value(i).to_string(),
                window_seq: seq.value(i),
                t_last_ns: t_last.value(i),
                score: score.value(i),
                window_created_ns: wc.value(i),
                scored_ns: sc.value(i),
            })
            .collect())
    }

    fn wall_ns(&self) -> i64 {
        self.scored_ns
    }
}

fn opt_f64f(name: &str) -> Field {
    Field::new(name, DataType::Float64, true)
}

/// One axis of every row's optional 10 points, as a nullable list column.
fn opt_axis(rows: &[Option<[Point; HORIZON]>], axis: usize) -> ArrayRef {
    flat_list(
        rows.iter()
            .map(|r| r.map(|pts| pts.iter().map(|p| p[axis]).collect())),
    )
}

/// A nullable list column of exactly 10 numbers per row, back to arrays.
fn read_ten(b: &RecordBatch, name: &str) -> Result<Vec<Option<[f64; HORIZON]>>, ColumnError> {
    read_flat_list(b, name)?
        .into_iter()
        .enumerate()
        .map(|(i, v)| match v {
            None => Ok(None),
            Some(v) if v.len() == HORIZON => Ok(Some(std::array::from_fn(|k| v[k]))),
            Some(v) => Err(ColumnError::value(
                i,
                name,
                format!("{} numbers, not {HORIZON}", v.len()),
            )),
        })
        .collect()
}

/// Three nullable per-axis list columns (`<prefix>x`, …) back to optional points.
fn read_axes(b: &RecordBatch, prefix: &str) -> Result<Vec<Option<[Point; HORIZON]>>, ColumnError> {
    let cols: Vec<_> = ["x", "y", "z"]
        .iter()
        .map(|a| read_ten(b, &format!("{prefix}{a}")))
        .collect::<Result<_, _>>()?;
    (0..b.num_rows())
        .map(|i| match (cols[0][i], cols[1][i], cols[2][i]) {
            (Some(x), Some(y), Some(z)) => Ok(Some(std::array::from_fn(|k| [x[k], y[k], z[k]]))),
            (None, None, None) => Ok(None),
            _ => Err(ColumnError::value(
                i,
                &format!("{prefix}x"),
                format!("{prefix}x, {prefix}y, {prefix}z are not all set or all null"),
            )),
        })
        .collect()
}

impl Row for PredictionError {
    const TABLE: &'static str = "error";

    fn schema() -> SchemaRef {
        Arc::new(Schema::new(vec![
            utf8("site"),
            utf8("vehicle"),
            utf8("frame"),
            utf8("model"),
            utf8("model_version"),
            u64f("window_seq"),
            i64f("t_last_ns"),
            f64f("dt"),
            // evaluated, incomplete or orphan; the lists below are null unless evaluated.
            utf8("outcome"),
            // Per point k = 1..10: the distance of prediction and truth.
            list_field("errors"),
            // Per point, prediction minus truth on each axis.
            list_field("diff_x"),
            list_field("diff_y"),
            list_field("diff_z"),
            // What really followed, resampled at dt.
            list_field("truth_x"),
            list_field("truth_y"),
            list_field("truth_z"),
            i64f("window_created_ns"),
            i64f("predicted_ns"),
            i64f("judged_ns"),
        ]))
    }

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, ArrowError> {
        let diffs: Vec<_> = rows.iter().map(|r| r.diffs).collect();
        let truth: Vec<_> = rows.iter().map(|r| r.truth).collect();
        RecordBatch::try_new(
            Self::schema(),
            vec![
                strings(rows.iter().map(|r| r.site.as_str())),
                strings(rows.iter().map(|r| r.vehicle.as_str())),
                strings(rows.iter().map(|r| r.frame.as_str())),
                strings(rows.iter().map(|r| r.model.as_str())),
                strings(rows.iter().map(|r| r.model_version.as_str())),
                u64s(rows.iter().map(|r| r.window_seq)),
                i64s(rows.iter().map(|r| r.t_last_ns)),
                f64s(rows.iter().map(|r| r.dt)),
                strings(rows.iter().map(|r| r.outcome.name())),
                flat_list(rows.iter().map(|r| r.errors.map(|e| e.to_vec()))),
                opt_axis(&diffs, 0),
                opt_axis(&diffs, 1),
                opt_axis(&diffs, 2),
                opt_axis(&truth, 0),
                opt_axis(&truth, 1),
                opt_axis(&truth, 2),
                i64s(rows.iter().map(|r| r.window_created_ns)),
                i64s(rows.iter().map(|r| r.predicted_ns)),
                i64s(rows.iter().map(|r| r.judged_ns)),
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, ColumnError> {
        let (site, vehicle, frame) = (
            string_col(b, "site")?,
            string_col(b, "vehicle")?,
            string_col(b, "frame")?,
        );
        let (model, version, outcome) = (
            string_col(b, "model")?,
            string_col(b, "model_version")?,
            string_col(b, "outcome")?,
        );
        let (seq, t_last, dt) = (
            u64_col(b, "window_seq")?,
            i64_col(b, "t_last_ns")?,
            f64_col(b, "dt")?,
        );
        let (wc, pr, jd) = (
            i64_col(b, "window_created_ns")?,
            i64_col(b, "predicted_ns")?,
            i64_col(b, "judged_ns")?,
        );
        let errors = read_ten(b, "errors")?;
        let diffs = read_axes(b, "diff_")?;
        let truth = read_axes(b, "truth_")?;
        (0..b.num_rows())
            .map(|i| {
                let o = outcome.value(i);
                Ok(PredictionError {
                    site: site.value(i).to_string(),
                    vehicle: vehicle.value(i).to_string(),
                    frame: frame.value(i).to_string(),
                    model: model.value(i).to_string(),
                    model_version: version.value(i).to_string(),
                    window_seq: seq.value(i),
                    t_last_ns: t_last.value(i),
                    dt: dt.value(i),
                    outcome: Outcome::parse(o).ok_or_else(|| {
                        ColumnError::value(i, "outcome", format!("{o:?} is no outcome"))
                    })?,
                    errors: errors[i],
                    diffs: diffs[i],
                    truth: truth[i],
                    window_created_ns: wc.value(i),
                    predicted_ns: pr.value(i),
                    judged_ns: jd.value(i),
                })
            })
            .collect()
    }

    fn wall_ns(&self) -> i64 {
        self.judged_ns
    }
}

impl Row for Accuracy {
    const TABLE: &'static str = "accuracy";

    fn schema() -> SchemaRef {
        Arc::new(Schema::new(vec![
            utf8("site"),
            utf8("model"),
            // since_start, or recent (the last `seconds`).
            utf8("span"),
            f64f("seconds"),
            u64f("predictions"),
            u64f("evaluated"),
            u64f("incomplete"),
            u64f("orphan"),
            // Per point k = 1..10, the mean error; null when none was evaluated.
            list_field("per_point"),
            opt_f64f("ade"),
            i64f("at_ns"),
        ]))
    }

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, ArrowError> {
        RecordBatch::try_new(
            Self::schema(),
            vec![
                strings(rows.iter().map(|r| r.site.as_str())),
                strings(rows.iter().map(|r| r.model.as_str())),
                strings(rows.iter().map(|r| r.span.as_str())),
                f64s(rows.iter().map(|r| r.seconds)),
                u64s(rows.iter().map(|r| r.predictions)),
                u64s(rows.iter().map(|r| r.evaluated)),
                u64s(rows.iter().map(|r| r.incomplete)),
                u64s(rows.iter().map(|r| r.orphan)),
                flat_list(rows.iter().map(|r| r.per_point.map(|p| p.to_vec()))),
                Arc::new(Float64Array::from_iter(rows.iter().map(|r| r.ade))),
                i64s(rows.iter().map(|r| r.at_ns)),
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, ColumnError> {
        let (site, model, span) = (
            string_col(b, "site")?,
            string_col(b, "model")?,
            string_col(b, "span")?,
        );
        let seconds = f64_col(b, "seconds")?;
        let (n, ev, inc, orph) = (
            u64_col(b, "predictions")?,
            u64_col(b, "evaluated")?,
            u64_col(b, "incomplete")?,
            u64_col(b, "orphan")?,
        );
        let per_point = read_ten(b, "per_point")?;
        let ade = typed::<Float64Array>(b, "ade", "double")?;
        let at = i64_col(b, "at_ns")?;
        Ok((0..b.num_rows())
            .map(|i| Accuracy {
                site: site.value(i).to_string(),
                model: model.value(i).to_string(),
                span: span.value(i).to_string(),
                seconds: seconds.value(i),
                predictions: n.value(i),
                evaluated: ev.value(i),
                incomplete: inc.value(i),
                orphan: orph.value(i),
                per_point: per_point[i],
                ade: (!ade.is_null(i)).then(|| ade.value(i)),
                at_ns: at.value(i),
            })
            .collect())
    }

    fn wall_ns(&self) -> i64 {
        self.at_ns
    }
}

impl Row for Alert {
    const TABLE: &'static str = "alert";

    fn schema() -> SchemaRef {
        Arc::new(Schema::new(vec![
            utf8("site"),
            utf8("vehicle"),
            utf8("model"),
            utf8("model_version"),
            u64f("window_seq"),
            i64f("t_last_ns"),
            f64f("dt"),
            // The score that alerted (energy or discriminator), its p-value and the threshold.
            utf8("score"),
            f64f("p_value"),
            f64f("alpha"),
            f64f("energy"),
            f64f("energy_p"),
            f64f("discriminator"),
            f64f("discriminator_p"),
            i64f("window_created_ns"),
            i64f("alerted_ns"),
        ]))
    }

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, ArrowError> {
        RecordBatch::try_new(
            Self::schema(),
            vec![
                strings(rows.iter().map(|r| r.site.as_str())),
                strings(rows.iter().map(|r| r.vehicle.as_str())),
                strings(rows.iter().map(|r| r.model.as_str())),
                strings(rows.iter().map(|r| r.model_version.as_str())),
                u64s(rows.iter().map(|r| r.window_seq)),
                i64s(rows.iter().map(|r| r.t_last_ns)),
                f64s(rows.iter().map(|r| r.dt)),
                strings(rows.iter().map(|r| r.score.as_str())),
                f64s(rows.iter().map(|r| r.p_value)),
                f64s(rows.iter().map(|r| r.alpha)),
                f64s(rows.iter().map(|r| r.energy)),
                f64s(rows.iter().map(|r| r.energy_p)),
                f64s(rows.iter().map(|r| r.discriminator)),
                f64s(rows.iter().map(|r| r.discriminator_p)),
                i64s(rows.iter().map(|r| r.window_created_ns)),
                i64s(rows.iter().map(|r| r.alerted_ns)),
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, ColumnError> {
        let (site, vehicle, model, version, score) = (
            string_col(b, "site")?,
            string_col(b, "vehicle")?,
            string_col(b, "model")?,
            string_col(b, "model_version")?,
            string_col(b, "score")?,
        );
        let seq = u64_col(b, "window_seq")?;
        let (t_last, created, alerted) = (
            i64_col(b, "t_last_ns")?,
            i64_col(b, "window_created_ns")?,
            i64_col(b, "alerted_ns")?,
        );
        let (dt, p, alpha) = (
            f64_col(b, "dt")?,
            f64_col(b, "p_value")?,
            f64_col(b, "alpha")?,
        );
        let (energy, energy_p) = (f64_col(b, "energy")?, f64_col(b, "energy_p")?);
        let (disc, disc_p) = (f64_col(b, "discriminator")?, f64_col(b, "discriminator_p")?);
        Ok((0..b.num_rows())
            .map(|i| Alert {
                site: site.value(i).to_string(),
                vehicle: vehicle.value(i).to_string(),
                model: model.value(i).to_string(),
                model_version: version.value(i).to_string(),
                window_seq: seq.value(i),
                t_last_ns: t_last.value(i),
                dt: dt.value(i),
                score: score.value(i).to_string(),
                p_value: p.value(i),
                alpha: alpha.value(i),
                energy: energy.value(i),
                energy_p: energy_p.value(i),
                discriminator: disc.value(i),
                discriminator_p: disc_p.value(i),
                window_created_ns: created.value(i),
                alerted_ns: alerted.value(i),
            })
            .collect())
    }

    fn wall_ns(&self) -> i64 {
        self.alerted_ns
    }
}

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
    use super::*;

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

    #[test]
    fn schema_files_match_the_code() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas/parquet");
        for (table, version, schema) in [
            (Position::TABLE, Position::VERSION, Position::schema()),
            (Window::TABLE, Window::VERSION, Window::schema()),
            (Prediction::TABLE, Prediction::VERSION, Prediction::schema()),
            (Score::TABLE, Score::VERSION, Score::schema()),
            (
                PredictionError::TABLE,
                PredictionError::VERSION,
                PredictionError::schema(),
            ),
            (Accuracy::TABLE, Accuracy::VERSION, Accuracy::schema()),
            (Alert::TABLE, Alert::VERSION, Alert::schema()),
        ] {
            let want = serde_json::json!({
                "table": table,
                "version": version,
                "partitioning": "date=YYYY-MM-DD (UTC, from the row's wall-clock time)",
                "columns": schema_json(&schema),
            });
            let path = dir.join(format!("{table}.v{version}.json"));
            if std::env::var_os("TOUCHDOWN_BLESS").is_some() {
                std::fs::create_dir_all(&dir).unwrap();
                std::fs::write(&path, serde_json::to_string_pretty(&want).unwrap() + "\n").unwrap();
            }
            let have: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
            assert_eq!(
                have,
                want,
                "{} differs from the code (TOUCHDOWN_BLESS=1 rewrites it)",
                path.display()
            );
        }
    }
}
