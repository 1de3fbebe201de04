//! LoggedFlight logs, `flight_id,t,x,y,z` (the raw motion-capture format of
//! `../shared/data/real-raw`), as CSV or Parquet: one flight per `flight_id`, `t` in seconds.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{Array, Float64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use tracing::warn;

use crate::core::msg::{Point, validate_id};

use super::{FormatError, file_err};
use crate::core::column::{ColumnError, typed};

/// One flight: its samples in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedFlight {
    pub id: String,
    /// `(t seconds, point)`, in the order logged.
    pub samples: Vec<(f64, Point)>,
}

/// Flights read from a log, and the rows that were refused, by reason.
#[derive(Debug, Clone, Default)]
pub struct FlightLog {
    pub flights: Vec<LoggedFlight>,
    pub dropped: BTreeMap<String, u64>,
}

impl FlightLog {
    pub fn rows(&self) -> usize {
        self.flights.iter().map(|f| f.samples.len()).sum()
    }
}

struct Collector<'a> {
    path: &'a Path,
    select: &'a [String],
    index: HashMap<String, usize>,
    out: FlightLog,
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
            self.out.flights.push(LoggedFlight {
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
pub fn read_flights(path: &Path, select: &[String]) -> Result<FlightLog, FormatError> {
    let mut c = Collector {
        path,
        select,
        index: HashMap::new(),
        out: FlightLog::default(),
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

fn read_flights_csv(path: &Path, c: &mut Collector) -> Result<(), FormatError> {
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

fn read_flights_parquet(path: &Path, c: &mut Collector) -> Result<(), FormatError> {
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
pub fn string_col<'b>(batch: &'b RecordBatch, name: &str) -> Result<&'b StringArray, ColumnError> {
    typed(batch, name, "utf8")
}

pub fn f64_col<'b>(batch: &'b RecordBatch, name: &str) -> Result<&'b Float64Array, ColumnError> {
    typed(batch, name, "float64")
}

/// Writes flights as a zstd Parquet flight log (the format `read_flights` reads).
pub fn write_flights_parquet(path: &Path, flights: &[LoggedFlight]) -> Result<(), FormatError> {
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
