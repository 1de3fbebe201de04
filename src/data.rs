//! Readers and writers of the offline data formats.
//!
//! - Flight logs, `flight_id,t,x,y,z` (the raw motion-capture format of
//!   `../shared/data/real-raw`), as CSV or Parquet: one flight per `flight_id`, `t` in seconds.
//! - Window files, `traj_id,step,x,y,z` (the paper's datasets): 20 rows per trajectory,
//!   steps 0..9 observed, 10..19 the future.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{Array, Float64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use thiserror::Error;
use tracing::warn;

use crate::msg::{Point, validate_id};

#[derive(Debug, Error)]
pub enum DataError {
    #[error("{path}: {why}")]
    File { path: PathBuf, why: String },
}

fn file_err(path: &Path, why: impl ToString) -> DataError {
    DataError::File {
        path: path.to_path_buf(),
        why: why.to_string(),
    }
}

/// One flight: its samples in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct Flight {
    pub id: String,
    /// `(t seconds, point)`, in the order logged.
    pub samples: Vec<(f64, Point)>,
}

/// Flights read from a log, and the rows that were refused, by reason.
#[derive(Debug, Clone, Default)]
pub struct Flights {
    pub flights: Vec<Flight>,
    pub dropped: BTreeMap<String, u64>,
}

impl Flights {
    pub fn rows(&self) -> usize {
        self.flights.iter().map(|f| f.samples.len()).sum()
    }
}

struct Collector<'a> {
    path: &'a Path,
    select: &'a [String],
    index: HashMap<String, usize>,
    out: Flights,
}

impl Collector<'_> {
    fn drop_row(&mut self, reason: &str, line: usize, why: &str) {
        let n = self.out.dropped.entry(reason.to_string()).or_insert(0);
        *n += 1;
        if *n <= 5 {
            warn!(file = %self.path.display(), line, reason, "row dropped: {why}");
        }
    }

    fn push(&mut self, line: usize, id: &str, t: f64, p: Point) {
        if !self.select.is_empty() && !self.select.iter().any(|s| s == id) {
            return;
        }
        if let Err(e) = validate_id("vehicle", id) {
            return self.drop_row("invalid_vehicle", line, &e.to_string());
        }
        if !t.is_finite() || !p.iter().all(|v| v.is_finite()) {
            return self.drop_row("non_finite", line, "t, x, y or z is not a finite number");
        }
        let i = *self.index.entry(id.to_string()).or_insert_with(|| {
            self.out.flights.push(Flight {
                id: id.to_string(),
                samples: Vec::new(),
            });
            self.out.flights.len() - 1
        });
        self.out.flights[i].samples.push((t, p));
    }
}

/// Reads a flight log (`.csv` or `.parquet`), keeping only `select` flights if not empty.
/// Malformed rows are dropped, counted and logged; a file that cannot be read is an error.
pub fn read_flights(path: &Path, select: &[String]) -> Result<Flights, DataError> {
    let mut c = Collector {
        path,
        select,
        index: HashMap::new(),
        out: Flights::default(),
    };
    match path.extension().and_then(|e| e.to_str()) {
        Some("parquet") => read_flights_parquet(path, &mut c)?,
        _ => read_flights_csv(path, &mut c)?,
    }
    if !select.is_empty() {
        for s in select {
            if !c.index.contains_key(s) {
                return Err(file_err(path, format!("no flight {s:?} in the file")));
            }
        }
    }
    Ok(c.out)
}

const FLIGHT_COLUMNS: [&str; 5] = ["flight_id", "t", "x", "y", "z"];

fn read_flights_csv(path: &Path, c: &mut Collector) -> Result<(), DataError> {
    let mut rdr = csv::ReaderBuilder::new()
        .flexible(true)
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| file_err(path, e))?;
    let header = rdr.headers().map_err(|e| file_err(path, e))?.clone();
    if header.iter().collect::<Vec<_>>() != FLIGHT_COLUMNS {
        return Err(file_err(
            path,
            format!("header must be flight_id,t,x,y,z, found {:?}", header),
        ));
    }
    for rec in rdr.records() {
        let rec = match rec {
            Ok(r) => r,
            Err(e) => {
                let line = e.position().map(|p| p.line() as usize).unwrap_or(0);
                c.drop_row("malformed_row", line, &e.to_string());
                continue;
            }
        };
        let line = rec.position().map(|p| p.line() as usize).unwrap_or(0);
        if rec.len() != 5 {
            c.drop_row(
                "malformed_row",
                line,
                &format!("{} fields, expected 5", rec.len()),
            );
            continue;
        }
        let nums: Result<Vec<f64>, _> = (1..5).map(|i| rec[i].parse::<f64>()).collect();
        match nums {
            Ok(v) => c.push(line, &rec[0], v[0], [v[1], v[2], v[3]]),
            Err(e) => c.drop_row("malformed_row", line, &format!("not a number: {e}")),
        }
    }
    Ok(())
}

fn read_flights_parquet(path: &Path, c: &mut Collector) -> Result<(), DataError> {
    let f = File::open(path).map_err(|e| file_err(path, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(f)
        .and_then(|b| b.build())
        .map_err(|e| file_err(path, e))?;
    let mut row = 0usize;
    for batch in reader {
        let batch = batch.map_err(|e| file_err(path, e))?;
        let ids = string_col(&batch, "flight_id").map_err(|e| file_err(path, e))?;
        let cols: Vec<&Float64Array> = FLIGHT_COLUMNS[1..]
            .iter()
            .map(|n| f64_col(&batch, n))
            .collect::<Result<_, _>>()
            .map_err(|e| file_err(path, e))?;
        for i in 0..batch.num_rows() {
            row += 1;
            if ids.is_null(i) || cols.iter().any(|c| c.is_null(i)) {
                c.drop_row("malformed_row", row, "null value");
                continue;
            }
            let v: Vec<f64> = cols.iter().map(|c| c.value(i)).collect();
            c.push(row, ids.value(i), v[0], [v[1], v[2], v[3]]);
        }
    }
    Ok(())
}

/// A column as UTF-8 strings, or a message naming it.
pub fn string_col<'b>(batch: &'b RecordBatch, name: &str) -> Result<&'b StringArray, String> {
    batch
        .column_by_name(name)
        .ok_or_else(|| format!("no column {name:?}"))?
        .as_any()
        .downcast_ref::<StringArray>()
        .ok_or_else(|| format!("column {name:?} is not utf8"))
}

/// A column as f64, or a message naming it.
pub fn f64_col<'b>(batch: &'b RecordBatch, name: &str) -> Result<&'b Float64Array, String> {
    batch
        .column_by_name(name)
        .ok_or_else(|| format!("no column {name:?}"))?
        .as_any()
        .downcast_ref::<Float64Array>()
        .ok_or_else(|| format!("column {name:?} is not float64"))
}

/// Writes flights as a zstd Parquet flight log (the format `read_flights` reads).
pub fn write_flights_parquet(path: &Path, flights: &[Flight]) -> Result<(), DataError> {
    let schema = Arc::new(Schema::new(
        FLIGHT_COLUMNS
            .iter()
            .map(|n| {
                Field::new(
                    *n,
                    if *n == "flight_id" {
                        DataType::Utf8
                    } else {
                        DataType::Float64
                    },
                    false,
                )
            })
            .collect::<Vec<_>>(),
    ));
    let rows = flights
        .iter()
        .flat_map(|f| f.samples.iter().map(move |s| (f.id.as_str(), s)));
    let ids: StringArray = rows.clone().map(|(id, _)| Some(id)).collect();
    let col = |k: usize| -> Float64Array {
        rows.clone()
            .map(|(_, (t, p))| if k == 0 { *t } else { p[k - 1] })
            .collect()
    };
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            Arc::new(ids),
            Arc::new(col(0)),
            Arc::new(col(1)),
            Arc::new(col(2)),
            Arc::new(col(3)),
        ],
    )
    .map_err(|e| file_err(path, e))?;
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(parquet::basic::Compression::ZSTD(
            parquet::basic::ZstdLevel::try_new(19).map_err(|e| file_err(path, e))?,
        ))
        .build();
    let f = File::create(path).map_err(|e| file_err(path, e))?;
    let mut w = ArrowWriter::try_new(f, schema, Some(props)).map_err(|e| file_err(path, e))?;
    w.write(&batch).map_err(|e| file_err(path, e))?;
    w.close().map_err(|e| file_err(path, e))?;
    Ok(())
}

/// Number of points in one window of the paper's files.
pub const WINDOW_POINTS: usize = 20;

/// One trajectory of a window file: 10 observed points then 10 future points.
pub type Trajectory = [Point; WINDOW_POINTS];

/// Reads a window file (`traj_id,step,x,y,z`). Strict: offline evaluation data with a hole is
/// an error naming the trajectory, not a silent skip.
pub fn read_windows(path: &Path) -> Result<Vec<Trajectory>, DataError> {
    Ok(read_windows_with_ids(path)?
        .into_iter()
        .map(|(_, t)| t)
        .collect())
}

/// Writes trajectories as a window file (`traj_id,step,x,y,z`, ids from 0), the format
/// [`read_windows`] reads.
pub fn write_windows(path: &Path, trajs: &[Trajectory]) -> Result<(), DataError> {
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
pub fn read_windows_with_ids(path: &Path) -> Result<Vec<(u64, Trajectory)>, DataError> {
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
