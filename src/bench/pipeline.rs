//! `touchdown bench pipeline`: throughput of a whole pipeline, each run its own
//! `touchdown run` process, this build beside others (`--against`), interleaved round by round
//! so that the shared machine's noise falls on all of them alike.
//!
//! Per run: positions (what the sources sent), windows (what the window stages sent), the
//! process's wall time from spawn to exit (start-up, model loading and the sinks' last flush
//! included), its CPU time over that wall time (cores used) and its peak resident memory, from
//! the kernel's accounting of the child (`wait4`). Sinks write under `OUT/<build>/run-<i>/`,
//! relative to where the benchmark runs (never beside the pipeline file).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use crate::pipeline::{Override, Pipeline, PipelineError, Role};

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("{build} run {run} failed ({status}); its log: {log}")]
    Failed {
        build: String,
        run: usize,
        status: String,
        log: String,
    },
    #[error("{0}: {1}")]
    Summary(String, String),
}

/// A build to measure: its name in the table and its binary.
#[derive(Debug, Clone)]
pub struct Build {
    pub name: String,
    pub exe: PathBuf,
    /// Settings of this build's runs only (`ID.KEY=VALUE`, as `--set` takes them), after the
    /// ones every run gets: a variant of one build (`--variant`).
    pub sets: Vec<String>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchRun {
    pub build: String,
    pub run: usize,
    pub positions: u64,
    pub windows: u64,
    pub seconds: f64,
    pub positions_per_sec: f64,
    pub windows_per_sec: f64,
    pub cores: f64,
    pub max_rss_mib: f64,
}

/// `target.key=value` as `--set` takes it.
fn set_arg(o: &Override) -> String {
    match &o.target {
        Some(t) => format!("{t}.{}={}", o.key, o.value),
        None => format!("{}={}", o.key, o.value),
    }
}

/// Waits for `child`, with its CPU seconds and peak RSS in bytes.
fn wait_with_usage(child: &std::process::Child) -> std::io::Result<(i32, f64, f64)> {
    let mut status = 0;
    // SAFETY: a zeroed rusage is a valid value for wait4 to fill.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: waits for our own child by pid; status and usage are valid for writes. The
    // Child handle is not waited on again.
    let pid = unsafe { libc::wait4(child.id() as libc::pid_t, &mut status, 0, &mut usage) };
    if pid < 0 {
        return Err(std::io::Error::last_os_error());
    }
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    let cpu = secs(usage.ru_utime) + secs(usage.ru_stime);
    // Linux reports ru_maxrss in KiB.
    Ok((status, cpu, usage.ru_maxrss as f64 * 1024.0))
}

/// One run of `build`: the pipeline with `overrides`, its sinks under `dir`.
fn run_once(
    build: &Build,
    run: usize,
    path: &Path,
    overrides: &[Override],
    dir: &Path,
) -> Result<BenchRun, BenchError> {
    let p0 = Pipeline::load(path, overrides)?;
    let mut args: Vec<String> = overrides.iter().map(set_arg).collect();
    args.extend(build.sets.iter().cloned());
    for e in p0.components.iter().filter(|e| e.role == Role::Sink) {
        args.push(format!(
            "{}.dir={:?}",
            e.id,
            dir.join(&e.id).display().to_string()
        ));
    }
    std::fs::create_dir_all(dir)?;
    let summary = dir.join("summary.json");
    let log = dir.join("run.log");
    let mut cmd = Command::new(&build.exe);
    cmd.arg("run").arg(path).arg("--no-listen");
    for a in &args {
        cmd.arg("--set").arg(a);
    }
    cmd.arg("--summary-json")
        .arg(&summary)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log)?);
    let t = Instant::now();
    let child = cmd.spawn()?;
    let (status, cpu, rss) = wait_with_usage(&child)?;
    let seconds = t.elapsed().as_secs_f64();
    if status != 0 {
        return Err(BenchError::Failed {
            build: build.name.clone(),
            run,
            status: format!("wait status {status}"),
            log: log.display().to_string(),
        });
    }
    let text = std::fs::read_to_string(&summary)?;
    let reports: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| BenchError::Summary(summary.display().to_string(), e.to_string()))?;
    let mut positions = 0;
    let mut windows = 0;
    for r in reports.as_array().into_iter().flatten() {
        let sent = r["counters"]["sent"].as_u64().unwrap_or(0);
        let id = r["id"].as_str().unwrap_or_default();
        if p0.entry(id).is_some_and(|e| e.role == Role::Source) {
            positions += sent;
        }
        if r["type_name"] == "window" {
            windows += sent;
        }
    }
    Ok(BenchRun {
        build: build.name.clone(),
        run,
        positions,
        windows,
        seconds,
        positions_per_sec: positions as f64 / seconds,
        windows_per_sec: windows as f64 / seconds,
        cores: cpu / seconds,
        max_rss_mib: rss / (1024.0 * 1024.0),
    })
}

/// Runs the pipeline `repeat` times for each build, interleaved (round 1 of every build, then
/// round 2, …), sinks writing under `out/<build>/run-<i>`.
pub fn bench_pipeline(
    path: &Path,
    overrides: &[Override],
    out: &Path,
    repeat: usize,
    builds: &[Build],
) -> Result<Vec<BenchRun>, BenchError> {
    let out = if out.is_absolute() {
        out.to_path_buf()
    } else {
        std::env::current_dir()?.join(out)
    };
    let path = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir()?.join(path)
    };
    let mut runs = Vec::new();
    for i in 0..repeat {
        for b in builds {
            let dir = out.join(&b.name).join(format!("run-{i}"));
            if dir.exists() {
                std::fs::remove_dir_all(&dir)?;
            }
            runs.push(run_once(b, i, &path, overrides, &dir)?);
        }
    }
    Ok(runs)
}
