//! `touchdown bench slow-client`: window-to-prediction latency of the demo with and without an
//! application that cannot keep up, side by side in one run.
//!
//! Each case runs the pipeline as its own `touchdown run` process, replayed at `speed`, and
//! measures latency from its Parquet rows (`predicted_ns − window_created_ns`, one clock). The
//! application is a zenoh session in this process, linked to the pipeline's by TCP (the
//! pipeline connects to it, so it is subscribed before the first prediction), subscribed to
//! `touchdown/<site>/prediction/**`: in case `slow` its callback sleeps `delay` a sample, in
//! case `stuck` it never returns while the pipeline runs. The rows of every case must equal
//! those of the case without a client: a client may lose samples, the pipeline nothing.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use zenoh::Wait;

use crate::bench::{ProcessBenchError, percentile};
use crate::bus::zenoh::ZenohBus;
use crate::bus::{BusConfig, BusError};
use crate::core::msg::{Position, Prediction, Score, Window};
use crate::formats::message_tables::{Row, TableError, read_table};

/// What to run.
pub struct SlowClientBench {
    /// The `touchdown` binary that runs the pipeline.
    pub exe: PathBuf,
    pub pipeline: PathBuf,
    /// Its site (the client's key is `touchdown/<site>/prediction/**`).
    pub site: String,
    /// Its Parquet sink's id.
    pub sink: String,
    pub speed: f64,
    /// The slow client's time per sample.
    pub delay: Duration,
    /// Where each case's Parquet and log go.
    pub out: PathBuf,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Case {
    /// No application.
    None,
    /// An application whose callback takes `delay` a sample.
    Slow,
    /// An application whose callback never returns while the pipeline runs.
    Stuck,
}

/// Latency of one model in one case, ms.
#[derive(Debug, Clone, Serialize)]
pub struct Latency {
    pub model: String,
    pub predictions: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

/// One case's result.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub case: Case,
    /// Wall time of the pipeline process.
    pub seconds: f64,
    /// Predictions the application's callback was given (`None`: no application).
    pub client_received: Option<u64>,
    /// Rows per table in Parquet.
    pub rows: BTreeMap<String, usize>,
    pub latency: Vec<Latency>,
}

fn free_port() -> Result<u16, std::io::Error> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Rows of a table, 0 when it has none.
fn count<R: Row>(dir: &Path) -> Result<usize, TableError> {
    match read_table::<R>(dir) {
        Ok(rows) => Ok(rows.len()),
        Err(TableError::NoTable { .. }) => Ok(0),
        Err(e) => Err(e),
    }
}

/// Per-model latency from a run's prediction table.
fn latencies(dir: &Path) -> Result<Vec<Latency>, TableError> {
    let mut by_model: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for p in read_table::<Prediction>(dir)? {
        by_model
            .entry(p.model)
            .or_default()
            .push((p.predicted_ns - p.window_created_ns) as f64 / 1e6);
    }
    Ok(by_model
        .into_iter()
        .map(|(model, mut v)| {
            v.sort_by(f64::total_cmp);
            Latency {
                model,
                predictions: v.len(),
                p50_ms: percentile(&v, 0.5),
                p99_ms: percentile(&v, 0.99),
                max_ms: v.last().copied().unwrap_or(f64::NAN),
            }
        })
        .collect())
}

/// Holds a stuck callback until the pipeline has ended.
#[derive(Default)]
struct Release {
    done: Mutex<bool>,
    cv: Condvar,
}

impl Release {
    fn wait(&self) {
        let mut done = self.done.lock().unwrap_or_else(|p| p.into_inner());
        while !*done {
            done = self.cv.wait(done).unwrap_or_else(|p| p.into_inner());
        }
    }
    fn release(&self) {
        *self.done.lock().unwrap_or_else(|p| p.into_inner()) = true;
        self.cv.notify_all();
    }
}

fn run_case(b: &SlowClientBench, case: Case) -> Result<CaseResult, ProcessBenchError> {
    let dir = b.out.join(format!("{case:?}").to_lowercase());
    if dir.exists() {
        std::fs::remove_dir_all(&dir)?;
    }
    std::fs::create_dir_all(&dir)?;
    // The sink resolves a relative dir against the pipeline file.
    let dir = std::fs::canonicalize(&dir)?;
    let received = Arc::new(AtomicU64::new(0));
    let release = Arc::new(Release::default());
    let stuck_once = Arc::new(AtomicBool::new(false));
    let mut client = None;
    let mut connect = Vec::new();
    if case != Case::None {
        let port = free_port()?;
        let ep = format!("tcp/127.0.0.1:{port}");
        let bus = ZenohBus::open(
            &BusConfig {
                listen: vec![ep.clone()],
                ..BusConfig::default()
            },
            &b.site,
        )?;
        let (got, rel, once, delay) = (
            received.clone(),
            release.clone(),
            stuck_once.clone(),
            b.delay,
        );
        let key = format!("touchdown/{}/prediction/**", b.site);
        let sub = bus
            .session()
            .declare_subscriber(key.clone())
            .callback(move |_sample| {
                got.fetch_add(1, Ordering::Relaxed);
                match case {
                    Case::Slow => std::thread::sleep(delay),
                    Case::Stuck if !once.swap(true, Ordering::Relaxed) => rel.wait(),
                    _ => {}
                }
            })
            .wait()
            .map_err(|e| BusError::Declare {
                what: "slow client's subscriber",
                key,
                source: e,
            })?;
        client = Some((bus, sub));
        connect = vec!["--connect".to_string(), ep];
    }
    let log = std::fs::File::create(dir.join("pipeline.log"))?;
    let started = Instant::now();
    let status = Command::new(&b.exe)
        .arg("run")
        .arg(&b.pipeline)
        .args(["--set", &format!("replay.speed={}", b.speed)])
        .args([
            "--set",
            &format!("{}.dir={:?}", b.sink, dir.display().to_string()),
        ])
        .arg("--no-listen")
        .args(&connect)
        .stdout(Stdio::null())
        .stderr(log)
        .status()?;
    let seconds = started.elapsed().as_secs_f64();
    release.release();
    if !status.success() {
        return Err(ProcessBenchError::Run(format!(
            "case {case:?}: the pipeline failed ({status}); see {}",
            dir.join("pipeline.log").display()
        )));
    }
    if let Some((bus, sub)) = client {
        drop(sub);
        crate::bus::Bus::close(&bus);
    }
    let mut rows = BTreeMap::new();
    rows.insert(Position::TABLE.to_string(), count::<Position>(&dir)?);
    rows.insert(Window::TABLE.to_string(), count::<Window>(&dir)?);
    rows.insert(Prediction::TABLE.to_string(), count::<Prediction>(&dir)?);
    rows.insert(Score::TABLE.to_string(), count::<Score>(&dir)?);
    Ok(CaseResult {
        case,
        seconds,
        client_received: (case != Case::None).then(|| received.load(Ordering::Relaxed)),
        rows,
        latency: latencies(&dir)?,
    })
}

/// Runs the cases in order; fails when a case's rows differ from the first's.
pub fn run(b: &SlowClientBench, cases: &[Case]) -> Result<Vec<CaseResult>, ProcessBenchError> {
    let mut out: Vec<CaseResult> = Vec::new();
    for &case in cases {
        tracing::info!(?case, "running");
        let r = run_case(b, case)?;
        if let Some(first) = out.first()
            && first.rows != r.rows
        {
            return Err(ProcessBenchError::Run(format!(
                "case {case:?} kept {:?} rows, case {:?} {:?}",
                r.rows, first.case, first.rows
            )));
        }
        out.push(r);
    }
    Ok(out)
}
