//! Sink `parquet`: writes every input to Parquet tables under `dir`.
//!
//! Layout: `<dir>/<table>/date=YYYY-MM-DD/part-<start>-<sink>-<n>.parquet`, one table per message
//! kind (`position`, `window`, `prediction`, `score`; see [`crate::formats::message_tables`]), zstd-compressed, the date
//! (UTC) taken from each row's wall-clock time. A file is written under a hidden temporary name
//! (`.part-….parquet.tmp`) and renamed when closed: on rotation (`max_rows` rows or `max_age`
//! seconds), at end of input, and on SIGTERM (the queue is drained first). So every
//! `*.parquet` file is complete and readable.
//!
//! A crash must not lose the open file: beside it, its journal (`.part-….parquet.arrows`, an
//! Arrow IPC stream, [`crate::formats::journal`]) gets every batch, synced to disk, at the
//! latest `flush_every` seconds after its first row arrived. Closing the Parquet file removes
//! the journal. A killed sink leaves the journal behind; the sink converts its own leftovers
//! into their Parquet files when it starts, and `touchdown recover DIR` converts any ([`recover`]).

use std::fs::File;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use serde::Deserialize;
use tracing::{debug, info};

use crate::bus::Payload;
use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io, Recv};
use crate::core::msg::{Data, Kind, with_data_kinds};
use crate::formats::journal::{self, Journal};
use crate::formats::message_tables::Row;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParquetConfig {
    /// Output directory (created); relative to the pipeline file.
    pub dir: PathBuf,
    /// Close a file after this many rows.
    #[serde(default = "default_max_rows")]
    pub max_rows: u64,
    /// Close a file this many seconds after it was opened.
    #[serde(default = "default_max_age")]
    pub max_age: f64,
    /// Rows buffered before they are handed to the Parquet writer (and rows per row group).
    #[serde(default = "default_batch_rows")]
    pub batch_rows: usize,
    /// zstd level, 1..=22.
    #[serde(default = "default_zstd_level")]
    pub zstd_level: i32,
    /// Rows reach the journal (and the disk) at most this many seconds after they arrived:
    /// the most a crash or power cut loses.
    #[serde(default = "default_flush_every")]
    pub flush_every: f64,
}

fn default_max_rows() -> u64 {
    1_000_000
}
fn default_max_age() -> f64 {
    300.0
}
fn default_batch_rows() -> usize {
    8192
}
fn default_zstd_level() -> i32 {
    3
}
fn default_flush_every() -> f64 {
    1.0
}

impl Spec for ParquetConfig {
    fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.max_rows == 0 {
            out.push("max_rows must be >= 1".into());
        }
        if !(self.max_age > 0.0 && self.max_age.is_finite()) {
            out.push(format!("max_age = {} must be > 0 seconds", self.max_age));
        }
        if self.batch_rows == 0 {
            out.push("batch_rows must be >= 1".into());
        }
        if !(self.flush_every > 0.0 && self.flush_every.is_finite()) {
            out.push(format!(
                "flush_every = {} must be > 0 seconds",
                self.flush_every
            ));
        }
        if ZstdLevel::try_new(self.zstd_level).is_err() {
            out.push(format!(
                "zstd_level = {} must be in 1..=22",
                self.zstd_level
            ));
        }
        out
    }

    fn accepts(&self, _t: &Topic) -> bool {
        true
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for ParquetConfig {
    const TYPE: &'static str = "parquet";
    const ROLE: Role = Role::Sink;
}

/// One writer per data kind, in [`Kind::ALL`] order (so `tables[kind as usize]` is its own).
macro_rules! table_writers {
    ($($kind:ident),* $(,)?) => {
        |dir: &Path, sink: &str, props: &WriterProperties, cfg: &ParquetConfig| -> Vec<Box<dyn Table>> {
            vec![$(
                Box::new(TableWriter::<$crate::core::msg::$kind>::new(
                    dir.join(<$crate::core::msg::$kind as Row>::TABLE),
                    sink.to_string(),
                    props.clone(),
                    cfg.clone(),
                )),
            )*]
        }
    };
}

impl ParquetConfig {
    pub fn build(&self, cx: &BuildCx) -> Result<ParquetSink, BuildError> {
        let dir = cx.resolve(&self.dir);
        writable(&dir)?;
        let level = ZstdLevel::try_new(self.zstd_level).map_err(|_| BuildError::OutOfRange {
            key: "zstd_level",
            value: self.zstd_level.to_string(),
            range: "1..=22",
        })?;
        let props = writer_props(level, self.batch_rows);
        let sink = cx.id().to_string();
        let make = with_data_kinds!(table_writers);
        let tables = make(&dir, &sink, &props, self);
        Ok(ParquetSink {
            dir,
            props,
            sink,
            tables,
            routes: Vec::new(),
        })
    }
}

/// How the sink writes Parquet: zstd at `level`, row groups of `batch_rows` (at least 1,024).
pub fn writer_props(level: ZstdLevel, batch_rows: usize) -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(level))
        .set_max_row_group_row_count(Some(batch_rows.max(1024)))
        .build()
}

/// [`writer_props`] with the sink's defaults.
pub fn default_writer_props() -> WriterProperties {
    let level = ZstdLevel::try_new(default_zstd_level()).unwrap_or_default();
    writer_props(level, default_batch_rows())
}

/// Refuses a directory that cannot be made or written, without making it: the nearest part of
/// it that exists must be a directory that is not read-only. (The tables' folders are made
/// when their first file opens.)
fn writable(dir: &Path) -> Result<(), BuildError> {
    let bad = |why: String| BuildError::File {
        path: dir.to_path_buf(),
        why,
    };
    let Some(existing) = dir.ancestors().find(|a| a.exists()) else {
        return Ok(());
    };
    let meta = std::fs::metadata(existing)
        .map_err(|e| bad(format!("cannot read {}: {e}", existing.display())))?;
    if !meta.is_dir() {
        return Err(bad(format!(
            "cannot create: {} is not a directory",
            existing.display()
        )));
    }
    if meta.permissions().readonly() {
        return Err(bad(format!(
            "cannot write: {} is read-only",
            existing.display()
        )));
    }
    Ok(())
}

/// Errors of writing one table.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {why}")]
pub struct WriteError {
    pub path: PathBuf,
    pub why: String,
}

impl From<WriteError> for ComponentError {
    fn from(e: WriteError) -> Self {
        ComponentError::File {
            path: e.path,
            why: e.why,
        }
    }
}

impl From<journal::JournalError> for WriteError {
    fn from(e: journal::JournalError) -> Self {
        WriteError {
            path: e.path,
            why: e.why,
        }
    }
}

struct OpenFile {
    writer: ArrowWriter<File>,
    journal: Journal,
    tmp: PathBuf,
    path: PathBuf,
    day: String,
    rows: u64,
}

/// One table: buffered rows and the file being written.
pub struct TableWriter<R: Row> {
    dir: PathBuf,
    sink: String,
    props: WriterProperties,
    cfg: ParquetConfig,
    started_ns: i64,
    buf: Vec<R>,
    buf_day: Option<String>,
    /// When the oldest buffered row arrived (it must reach the journal `flush_every` after).
    buf_since: Option<Instant>,
    open: Option<OpenFile>,
    next_file: u64,
    /// When the first row of the current file arrived (its age counts from then).
    first_row_at: Option<Instant>,
    /// Files closed so far.
    pub closed: Vec<PathBuf>,
    pub rows: u64,
}

fn day_of(ns: i64) -> String {
    chrono::DateTime::from_timestamp_nanos(ns)
        .format("%Y-%m-%d")
        .to_string()
}

impl<R: Row> TableWriter<R> {
    pub fn new(dir: PathBuf, sink: String, props: WriterProperties, cfg: ParquetConfig) -> Self {
        Self {
            dir,
            sink,
            props,
            cfg,
            started_ns: crate::core::msg::now_ns(),
            buf: Vec::new(),
            buf_day: None,
            buf_since: None,
            open: None,
            next_file: 0,
            first_row_at: None,
            closed: Vec::new(),
            rows: 0,
        }
    }

    fn err(path: &Path, e: impl ToString) -> WriteError {
        WriteError {
            path: path.to_path_buf(),
            why: e.to_string(),
        }
    }

    pub fn push(&mut self, row: R) -> Result<(), WriteError> {
        let day = day_of(row.wall_ns());
        if self.buf_day.as_ref().is_some_and(|d| *d != day) {
            // A new day starts a new partition: finish the old day's file.
            self.flush()?;
            self.close()?;
        }
        self.buf_day = Some(day);
        let now = Instant::now();
        self.first_row_at.get_or_insert(now);
        self.buf_since.get_or_insert(now);
        self.buf.push(row);
        if self.buf.len() >= self.cfg.batch_rows {
            self.flush()?;
        }
        Ok(())
    }

    /// Hands buffered rows to the file of their day, opening one if needed, rotating on size.
    fn flush(&mut self) -> Result<(), WriteError> {
        let Some(day) = self.buf_day.clone() else {
            return Ok(());
        };
        if self.buf.is_empty() {
            return Ok(());
        }
        if self.open.as_ref().is_some_and(|f| f.day != day) {
            self.close()?;
        }
        if self.open.is_none() {
            self.open = Some(self.create(&day)?);
        }
        let batch = R::to_batch(&self.buf).map_err(|e| Self::err(&self.dir, e))?;
        let n = self.buf.len() as u64;
        if let Some(f) = self.open.as_mut() {
            f.writer.write(&batch).map_err(|e| Self::err(&f.tmp, e))?;
            f.journal.append(&batch)?;
            f.rows += n;
        }
        self.rows += n;
        self.buf.clear();
        self.buf_since = None;
        if self
            .open
            .as_ref()
            .is_some_and(|f| f.rows >= self.cfg.max_rows)
        {
            self.close()?;
        }
        Ok(())
    }

    fn create(&mut self, day: &str) -> Result<OpenFile, WriteError> {
        let dir = self.dir.join(format!("date={day}"));
        std::fs::create_dir_all(&dir).map_err(|e| Self::err(&dir, e))?;
        let name = format!(
            "part-{}-{}-{:05}.parquet",
            self.started_ns, self.sink, self.next_file
        );
        self.next_file += 1;
        let path = dir.join(&name);
        let tmp = dir.join(format!(".{name}.tmp"));
        let file = File::create(&tmp).map_err(|e| Self::err(&tmp, e))?;
        let writer = ArrowWriter::try_new(file, R::schema(), Some(self.props.clone()))
            .map_err(|e| Self::err(&tmp, e))?;
        let journal = Journal::create(&dir.join(format!(".{name}{JOURNAL}")), &R::schema())?;
        debug!(file = %tmp.display(), "opened");
        Ok(OpenFile {
            writer,
            journal,
            tmp,
            path,
            day: day.to_string(),
            rows: 0,
        })
    }

    /// Finishes the open file: footer, fsync, rename to its final name.
    fn close(&mut self) -> Result<(), WriteError> {
        let Some(f) = self.open.take() else {
            return Ok(());
        };
        self.first_row_at = None;
        let file = f.writer.into_inner().map_err(|e| Self::err(&f.tmp, e))?;
        file.sync_all().map_err(|e| Self::err(&f.tmp, e))?;
        std::fs::rename(&f.tmp, &f.path).map_err(|e| Self::err(&f.path, e))?;
        f.journal.remove()?;
        info!(file = %f.path.display(), rows = f.rows, "parquet file closed");
        self.closed.push(f.path);
        Ok(())
    }

    /// When the current file (open, or still only buffered) must be closed by age.
    fn close_due(&self) -> Option<Instant> {
        self.first_row_at
            .map(|t| t + Duration::from_secs_f64(self.cfg.max_age))
    }

    /// When the buffered rows must reach the journal.
    fn flush_due(&self) -> Option<Instant> {
        self.buf_since
            .map(|t| t + Duration::from_secs_f64(self.cfg.flush_every))
    }

    /// The next moment something is due.
    fn deadline(&self) -> Option<Instant> {
        self.close_due().into_iter().chain(self.flush_due()).min()
    }

    /// Flushes rows that have waited `flush_every`; writes and closes the current file once
    /// `max_age` has passed.
    fn on_time(&mut self, now: Instant) -> Result<(), WriteError> {
        if self.close_due().is_some_and(|d| now >= d) {
            self.flush()?;
            self.close()?;
        } else if self.flush_due().is_some_and(|d| now >= d) {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes everything buffered and closes the file.
    pub fn finish(&mut self) -> Result<(), WriteError> {
        self.flush()?;
        self.close()
    }
}

/// One table of the sink, whatever its kind: what the sink asks of each.
trait Table: Send {
    /// The table's name, its directory under the sink's.
    fn name(&self) -> &'static str;
    /// Takes one message of the table's kind (a message of another kind is counted as
    /// malformed and dropped).
    fn push(&mut self, io: &mut Io, payload: Payload) -> Result<(), WriteError>;
    fn deadline(&self) -> Option<Instant>;
    fn on_time(&mut self, now: Instant) -> Result<(), WriteError>;
    fn finish(&mut self) -> Result<(), WriteError>;
    fn rows(&self) -> u64;
}

impl<R: Data + Row> Table for TableWriter<R> {
    fn name(&self) -> &'static str {
        R::TABLE
    }
    fn push(&mut self, io: &mut Io, payload: Payload) -> Result<(), WriteError> {
        match payload.decode::<R>() {
            Ok(m) => TableWriter::push(self, m),
            Err(e) => {
                io.drop_msg("malformed", e);
                Ok(())
            }
        }
    }
    fn deadline(&self) -> Option<Instant> {
        TableWriter::deadline(self)
    }
    fn on_time(&mut self, now: Instant) -> Result<(), WriteError> {
        TableWriter::on_time(self, now)
    }
    fn finish(&mut self) -> Result<(), WriteError> {
        TableWriter::finish(self)
    }
    fn rows(&self) -> u64 {
        self.rows
    }
}

pub struct ParquetSink {
    dir: PathBuf,
    props: WriterProperties,
    sink: String,
    tables: Vec<Box<dyn Table>>,
    /// Each input's table (an index into `tables`), found once when the run starts.
    routes: Vec<Option<usize>>,
}

impl ParquetSink {
    fn deadline(&self) -> Instant {
        self.tables
            .iter()
            .filter_map(|t| t.deadline())
            .min()
            .unwrap_or_else(|| Instant::now() + Duration::from_secs(3600))
    }

    fn on_time(&mut self, now: Instant) -> Result<(), WriteError> {
        for t in &mut self.tables {
            t.on_time(now)?;
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), WriteError> {
        for t in &mut self.tables {
            t.finish()?;
        }
        Ok(())
    }

    fn route(&mut self, io: &Io, input: usize) -> Option<usize> {
        while self.routes.len() <= input {
            let i = self.routes.len();
            let kind = io.input_topic(i).map(|t| t.message_kind());
            self.routes
                .push(kind.and_then(|k| Kind::ALL.iter().position(|a| *a == k)));
        }
        self.routes[input]
    }
}

/// How a journal's name ends: `.part-….parquet` + this.
const JOURNAL: &str = ".arrows";

/// One file recovered from its journal.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovered {
    /// The Parquet file written (or found already complete).
    pub path: PathBuf,
    /// Rows it holds from the journal.
    pub rows: usize,
    /// The journal ended inside a batch (rows after its last complete batch were lost).
    pub torn: bool,
}

/// The sink id in a journal's file name `.part-<start>-<sink>-<n>.parquet.arrows`.
fn sink_of(journal_name: &str) -> Option<&str> {
    let stem = journal_name
        .strip_prefix(".part-")?
        .strip_suffix(JOURNAL)?
        .strip_suffix(".parquet")?;
    let (_, rest) = stem.split_once('-')?;
    Some(rest.rsplit_once('-')?.0)
}

/// Converts every journal left under `dir` (each table's `date=` folders), or only those of
/// sink `only`, into the Parquet file it stood for, and removes it and the unfinished `.tmp`.
/// Run it when no sink is writing to `dir`: a running sink's journals are still growing.
pub fn recover(
    dir: &Path,
    only: Option<&str>,
    props: &WriterProperties,
) -> Result<Vec<Recovered>, WriteError> {
    let mut out = Vec::new();
    let io_err = |p: &Path, e: std::io::Error| WriteError {
        path: p.to_path_buf(),
        why: e.to_string(),
    };
    let Ok(tables) = std::fs::read_dir(dir) else {
        return Ok(out);
    };
    let mut journals = Vec::new();
    for table in tables.flatten().filter(|e| e.path().is_dir()) {
        let days = std::fs::read_dir(table.path()).map_err(|e| io_err(&table.path(), e))?;
        for day in days.flatten().filter(|e| e.path().is_dir()) {
            let files = std::fs::read_dir(day.path()).map_err(|e| io_err(&day.path(), e))?;
            for f in files.flatten() {
                let name = f.file_name().to_string_lossy().into_owned();
                let Some(sink) = sink_of(&name) else {
                    continue;
                };
                if only.is_none_or(|o| o == sink) {
                    journals.push(f.path());
                }
            }
        }
    }
    journals.sort();
    for j in journals {
        out.push(recover_one(&j, props)?);
    }
    Ok(out)
}

fn recover_one(journal_path: &Path, props: &WriterProperties) -> Result<Recovered, WriteError> {
    let err = |p: &Path, e: &dyn std::fmt::Display| WriteError {
        path: p.to_path_buf(),
        why: e.to_string(),
    };
    let name = journal_path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let base = name
        .strip_prefix('.')
        .and_then(|n| n.strip_suffix(JOURNAL))
        .ok_or_else(|| err(journal_path, &"not a journal's name"))?;
    let dir = journal_path.parent().unwrap_or(Path::new("."));
    let path = dir.join(base);
    let tmp = dir.join(format!(".{base}.tmp"));
    let got = journal::read(journal_path)?;
    let rows = got.rows();
    // A Parquet file already complete means the sink died between closing it and removing the
    // journal: the file is the truth.
    if !path.exists()
        && rows > 0
        && let Some(schema) = &got.schema
    {
        let file = File::create(&tmp).map_err(|e| err(&tmp, &e))?;
        let mut w = ArrowWriter::try_new(file, schema.clone(), Some(props.clone()))
            .map_err(|e| err(&tmp, &e))?;
        for b in &got.batches {
            w.write(b).map_err(|e| err(&tmp, &e))?;
        }
        let file = w.into_inner().map_err(|e| err(&tmp, &e))?;
        file.sync_all().map_err(|e| err(&tmp, &e))?;
        std::fs::rename(&tmp, &path).map_err(|e| err(&path, &e))?;
    }
    if tmp.exists() {
        std::fs::remove_file(&tmp).map_err(|e| err(&tmp, &e))?;
    }
    std::fs::remove_file(journal_path).map_err(|e| err(journal_path, &e))?;
    Ok(Recovered {
        path,
        rows,
        torn: got.torn,
    })
}

impl Component for ParquetSink {
    fn run(mut self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        let result = (|| -> Result<(), WriteError> {
            // What this sink's previous run journaled and could not close.
            for r in recover(&self.dir, Some(&self.sink), &self.props)? {
                info!(file = %r.path.display(), rows = r.rows, torn = r.torn, "recovered a killed run's file");
            }
            loop {
                let deadline = self.deadline();
                if Instant::now() >= deadline {
                    // Checked between messages too: a queue that never empties must not hold
                    // rows back from the journal.
                    self.on_time(Instant::now())?;
                    continue;
                }
                match io.recv_until(deadline) {
                    Recv::Msg(m) => {
                        if let Some(t) = self.route(io, m.input) {
                            self.tables[t].push(io, m.payload)?;
                        }
                    }
                    Recv::Timeout => self.on_time(Instant::now())?,
                    Recv::End => return Ok(()),
                }
            }
        })();
        // Close what is open even after an error: rows already written stay readable.
        let closed = self.finish();
        result?;
        closed?;
        let rows: Vec<String> = self
            .tables
            .iter()
            .map(|t| format!("{}={}", t.name(), t.rows()))
            .collect();
        info!(rows = %rows.join(" "), "parquet sink done");
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::component::UpstreamDt;
    use crate::component::harness::{self, drive};
    use crate::core::msg::{AnyMessage, HORIZON};
    use crate::core::msg::{Position, Prediction, Score, Window};
    use crate::formats::message_tables::read_table;

    fn sink_cx(inputs: &[Topic]) -> BuildCx<'_> {
        harness::cx(Path::new("."), "parquet", inputs, None, UpstreamDt::None)
    }

    /// Over the in-memory bus (queue of 2): every message of every input is a row of its
    /// table, read back from the Parquet files; building it made no directory (check writes
    /// nothing), and a directory under a file is refused at build.
    #[test]
    fn sinks_every_message_to_its_table_and_builds_without_writing() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("not/yet");
        let cfg: ParquetConfig =
            toml::from_str(&format!("dir = {:?}", out.display().to_string())).unwrap();
        let inputs = [
            Topic::Position,
            Topic::Window,
            Topic::Prediction { model: "cv".into() },
            Topic::Score,
        ];
        let sink = cfg.build(&sink_cx(&inputs)).expect("build");
        assert!(!out.exists(), "build created {}", out.display());
        let positions: Vec<Position> = (0..30).map(|i| pos(i, 1_700_000_000_000_000_000)).collect();
        let window = Window {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            dt: 0.1,
            max_gap: 0.5,
            points: [[1.0, 2.0, 3.0]; HORIZON],
            t_last_ns: 5,
            seq: 0,
            track: 0,
            created_ns: 1_700_000_000_000_000_000,
        };
        let prediction = Prediction {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            model: "cv".into(),
            model_version: "cv-1".into(),
            window_seq: 0,
            t_last_ns: 5,
            dt: 0.1,
            points: [[4.0, 5.0, 6.0]; HORIZON],
            samples: Some(vec![[[0.5; 3]; HORIZON]; 2]),
            cov: None,
            window_created_ns: 1_700_000_000_000_000_000,
            predicted_ns: 1_700_000_000_000_000_001,
        };
        let score = Score {
            site: "s".into(),
            vehicle: "v".into(),
            model: "cv".into(),
            scorer: "d".into(),
            window_seq: 0,
            t_last_ns: 5,
            score: -1.25,
            window_created_ns: 1_700_000_000_000_000_000,
            scored_ns: 1_700_000_000_000_000_002,
        };
        let msgs = vec![
            (
                inputs[0].clone(),
                positions
                    .iter()
                    .map(|p| ("v".to_string(), AnyMessage::Position(p.clone())))
                    .collect(),
            ),
            (
                inputs[1].clone(),
                vec![("v".to_string(), AnyMessage::Window(window.clone()))],
            ),
            (
                inputs[2].clone(),
                vec![("v".to_string(), AnyMessage::Prediction(prediction.clone()))],
            ),
            (
                inputs[3].clone(),
                vec![("v".to_string(), AnyMessage::Score(score.clone()))],
            ),
        ];
        let d = drive(Box::new(sink), "s", &msgs, None, 2).unwrap();
        d.assert_ran();
        let mut back: Vec<Position> = read_table(&out).unwrap();
        back.sort_by_key(|p| p.seq);
        assert_eq!(back, positions);
        assert_eq!(read_table::<Window>(&out).unwrap(), vec![window]);
        assert_eq!(read_table::<Prediction>(&out).unwrap(), vec![prediction]);
        assert_eq!(read_table::<Score>(&out).unwrap(), vec![score]);
        assert_eq!(d.counters.received, 33);

        let file = dir.path().join("a-file");
        std::fs::write(&file, "").unwrap();
        let under: ParquetConfig =
            toml::from_str(&format!("dir = {:?}", file.join("x").display().to_string())).unwrap();
        assert!(matches!(
            under.build(&sink_cx(&inputs)),
            Err(BuildError::File { .. })
        ));
    }

    fn pos(i: u64, recv_ns: i64) -> Position {
        Position {
            site: "s".into(),
            vehicle: "v".into(),
            source: "t".into(),
            frame: "site-enu".into(),
            t_ns: i as i64,
            recv_ns,
            seq: i,
            track: 0,
            end_of_track: false,
            x: i as f64,
            y: 0.0,
            z: 0.0,
        }
    }

    fn writer(dir: &Path, max_rows: u64, max_age: f64) -> TableWriter<Position> {
        let cfg = ParquetConfig {
            dir: dir.to_path_buf(),
            max_rows,
            max_age,
            batch_rows: 7,
            zstd_level: 3,
            flush_every: 3600.0,
        };
        TableWriter::new(
            dir.join(Position::TABLE),
            "sink".into(),
            WriterProperties::builder().build(),
            cfg,
        )
    }

    #[test]
    fn rotates_by_rows_and_by_day_and_every_file_is_complete() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = writer(dir.path(), 20, 3600.0);
        let day1 = 1_700_000_000_000_000_000; // 2023-11-14
        let day2 = day1 + 86_400_000_000_000;
        for i in 0..50 {
            w.push(pos(i, day1)).unwrap();
        }
        for i in 50..60 {
            w.push(pos(i, day2)).unwrap();
        }
        // Before finish, what is closed is readable and nothing partial is visible.
        assert!(!w.closed.is_empty());
        w.finish().unwrap();
        // 50 rows at most 20 (+ a batch) a file on day 1, then day 2 in its own partition.
        let names: Vec<String> = w.closed.iter().map(|p| p.display().to_string()).collect();
        assert!(
            names
                .iter()
                .filter(|n| n.contains("date=2023-11-14"))
                .count()
                >= 3,
            "{names:?}"
        );
        assert_eq!(
            names
                .iter()
                .filter(|n| n.contains("date=2023-11-15"))
                .count(),
            1,
            "{names:?}"
        );
        let rows: Vec<Position> = read_table(dir.path()).unwrap();
        let mut seqs: Vec<u64> = rows.iter().map(|p| p.seq).collect();
        seqs.sort();
        assert_eq!(seqs, (0..60).collect::<Vec<_>>());
        let tmp = std::fs::read_dir(dir.path().join("position/date=2023-11-14"))
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .ends_with(".tmp")
            })
            .count();
        assert_eq!(tmp, 0);
    }

    #[test]
    fn rotates_by_age() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = writer(dir.path(), 1_000_000, 0.5);
        w.push(pos(0, 0)).unwrap();
        let due = w.deadline().unwrap();
        w.on_time(due - Duration::from_millis(1)).unwrap();
        assert!(w.closed.is_empty(), "rotated before max_age");
        w.on_time(due).unwrap();
        assert_eq!(w.closed.len(), 1);
        assert_eq!(w.deadline(), None);
        let rows: Vec<Position> = read_table(dir.path()).unwrap();
        assert_eq!(rows.len(), 1);
    }

    /// A writer that dies without closing (as under SIGKILL) leaves its journal; recovery turns
    /// it into the Parquet file with every flushed row, and leaves nothing hidden behind.
    #[test]
    fn a_killed_writers_flushed_rows_are_recovered_into_parquet() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = writer(dir.path(), 1_000_000, 3600.0);
        w.cfg.flush_every = 0.5;
        let day = 1_700_000_000_000_000_000;
        for i in 0..5 {
            w.push(pos(i, day)).unwrap();
        }
        let due = w.flush_due().unwrap();
        assert_eq!(w.deadline(), Some(due));
        w.on_time(due - Duration::from_millis(1)).unwrap();
        assert_eq!(w.rows, 0, "flushed before flush_every");
        w.on_time(due).unwrap();
        assert_eq!(w.rows, 5);
        for i in 5..13 {
            w.push(pos(i, day)).unwrap(); // batch_rows = 7: 5..=11 are flushed, 12 stays buffered
        }
        drop(w);
        let table = dir.path().join("position/date=2023-11-14");
        let hidden = |d: &Path| {
            std::fs::read_dir(d)
                .unwrap()
                .flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
                .count()
        };
        assert_eq!(hidden(&table), 2, "the unfinished .tmp and its journal");
        assert!(
            !read_table::<Position>(dir.path()).is_ok_and(|r| !r.is_empty()),
            "no Parquet file is complete yet"
        );
        let props = WriterProperties::builder().build();
        // Another sink's leftovers are not this sink's to recover.
        assert!(
            recover(dir.path(), Some("other"), &props)
                .unwrap()
                .is_empty()
        );
        let got = recover(dir.path(), Some("sink"), &props).unwrap();
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].rows, 12);
        assert!(!got[0].torn);
        assert_eq!(hidden(&table), 0);
        let mut seqs: Vec<u64> = read_table::<Position>(dir.path())
            .unwrap()
            .iter()
            .map(|p| p.seq)
            .collect();
        seqs.sort();
        assert_eq!(seqs, (0..12).collect::<Vec<_>>());
        assert!(recover(dir.path(), None, &props).unwrap().is_empty());
    }

    #[test]
    fn a_journals_name_tells_its_sink() {
        assert_eq!(
            sink_of(".part-17-parquet-00003.parquet.arrows"),
            Some("parquet")
        );
        assert_eq!(
            sink_of(".part-17-my-sink-00003.parquet.arrows"),
            Some("my-sink")
        );
        assert_eq!(sink_of(".part-17-parquet-00003.parquet.tmp"), None);
        assert_eq!(sink_of("part-17-parquet-00003.parquet"), None);
    }
}
