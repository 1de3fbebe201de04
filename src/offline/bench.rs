//! `touchdown bench`: throughput of a whole pipeline run in one process.
//!
//! Runs the pipeline `repeat` times (each into a fresh output directory) and reports, per run
//! and as the median, the positions per second its sources published, from the start of the
//! run to the end of the last component (so the Parquet files are closed and complete).

use std::path::Path;
use std::time::Instant;

use crate::bus::BusError;
use crate::formats::message_tables::TableError;
use crate::pipeline::{Override, Pipeline, PipelineError, Role};
use crate::runtime::{RunError, run};

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    #[error(transparent)]
    Run(#[from] RunError),
}

/// What stops a benchmark that runs `touchdown` processes (`bench slow-client`, `bench soak`).
#[derive(Debug, thiserror::Error)]
pub enum ProcessBenchError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Table(#[from] TableError),
    #[error("{0}")]
    Run(String),
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchRun {
    pub positions: u64,
    pub seconds: f64,
    pub positions_per_sec: f64,
}

/// Runs the pipeline `repeat` times, sinks writing under `out/run-<i>`.
pub fn bench_pipeline(
    path: &Path,
    overrides: &[Override],
    out: &Path,
    repeat: usize,
) -> Result<Vec<BenchRun>, BenchError> {
    let mut runs = Vec::new();
    for i in 0..repeat {
        let mut ov = overrides.to_vec();
        let p0 = Pipeline::load(path, &ov)?;
        for e in p0.components.iter().filter(|e| e.role == Role::Sink) {
            let dir = out.join(format!("run-{i}")).join(&e.id);
            ov.push(Override {
                target: Some(e.id.clone()),
                key: "dir".into(),
                value: dir.display().to_string().into(),
            });
        }
        let p = Pipeline::load(path, &ov)?;
        let t = Instant::now();
        let reports = run(&p, None)?;
        let seconds = t.elapsed().as_secs_f64();
        let positions: u64 = reports
            .iter()
            .filter(|r| p.entry(&r.id).is_some_and(|e| e.role == Role::Source))
            .map(|r| r.counters.sent)
            .sum();
        runs.push(BenchRun {
            positions,
            seconds,
            positions_per_sec: positions as f64 / seconds,
        });
    }
    Ok(runs)
}

/// The value at quantile `q` of `sorted` (nearest rank), NaN when it is empty.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Median of a non-empty slice.
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

/// Items in one timed run at batch size `b`: about 2048, a whole number of batches.
pub fn run_length(b: usize) -> usize {
    (b * (2048 / b.max(1)).max(1)).max(b)
}

/// The median over `repeat` runs of `run`'s seconds per item, `items` items a run.
pub fn median_per_item<E>(
    repeat: usize,
    items: usize,
    mut run: impl FnMut() -> Result<(), E>,
) -> Result<f64, E> {
    let mut per_item = Vec::with_capacity(repeat);
    for _ in 0..repeat {
        let t = Instant::now();
        run()?;
        per_item.push(t.elapsed().as_secs_f64() / items.max(1) as f64);
    }
    Ok(median(&per_item))
}
