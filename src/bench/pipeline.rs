//! `touchdown bench`: throughput of a whole pipeline run in one process.
//!
//! Runs the pipeline `repeat` times (each into a fresh output directory) and reports, per run
//! and as the median, the positions per second its sources published, from the start of the
//! run to the end of the last component (so the Parquet files are closed and complete).

use std::path::Path;
use std::time::Instant;

use crate::pipeline::{Override, Pipeline, PipelineError, Role};
use crate::runtime::{RunError, run};

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    #[error(transparent)]
    Run(#[from] RunError),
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
