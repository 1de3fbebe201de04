//! `touchdown bench soak`: the simulator at `vehicles` vehicles through a whole pipeline
//! (window, cv and GMR predictors, Parquet sink), each component its own `touchdown stage`
//! process, a client of a `touchdown router` process, for `minutes`, with an application that
//! takes `delay` per prediction attached, and a stage killed (SIGKILL) and started again every
//! `kill_every` seconds, chosen by a seeded generator.
//!
//! At the end the source is stopped (SIGTERM: it ends its stream) and everything drains. It
//! reports: every position the source sent is in Parquet or counted lost by its sequence gap;
//! what each kill cost (windows or predictions not made while the stage was down, and when it
//! produced again); prediction latency per minute; each process's resident memory (`VmRSS`)
//! over time, its peak, and its growth from 2 minutes into its life to its end.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use zenoh::Wait;

use crate::analysis::report;
use crate::bench::{ProcessBenchError, percentile};
use crate::bus::zenoh::ZenohBus;
use crate::bus::{Bus, BusConfig, BusError, Mode};
use crate::core::msg::{Position, Prediction, Window, now_ns};
use crate::formats::message_tables::read_table;

pub struct SoakBench {
    pub exe: PathBuf,
    /// The repository root (models, router file).
    pub root: PathBuf,
    pub out: PathBuf,
    pub vehicles: u32,
    /// Simulator ticks per second (a tick is one vehicle-second: 1 = real time).
    pub rate: f64,
    pub minutes: f64,
    pub kill_every: f64,
    pub seed: u64,
    pub delay: Duration,
}

/// The stages that get killed.
const KILLABLE: [&str; 3] = ["window", "cv", "gmr"];
/// Every component, consumers first (they are waited for by their producers anyway).
const COMPONENTS: [&str; 5] = ["parquet", "gmr", "cv", "window", "sim"];
const SAMPLE_EVERY: Duration = Duration::from_secs(5);

/// One process's memory over time.
#[derive(Debug, Clone, Serialize)]
pub struct Memory {
    pub process: String,
    pub started_s: f64,
    pub ended_s: f64,
    /// (seconds since the soak started, VmRSS in kB).
    pub rss: Vec<(f64, u64)>,
    pub peak_kb: u64,
    /// RSS at the first sample at or after 2 minutes into the process's life (minute 2 of the
    /// soak for the first processes; a restarted stage warms up as they did), and at the last.
    pub at_2min_kb: Option<u64>,
    pub last_kb: u64,
    /// Growth from 2 minutes in to the last sample, percent (`None` if it did not live longer).
    pub growth_pct: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Kill {
    pub at_s: f64,
    pub stage: String,
    /// Seconds from the kill to the restarted stage's first output in Parquet.
    pub back_after_s: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Minute {
    pub minute: usize,
    pub model: String,
    pub predictions: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SoakResult {
    pub seconds: f64,
    pub sent_positions: u64,
    pub kept_positions: usize,
    pub losses: Vec<report::losses::SeqLosses>,
    pub windows: usize,
    /// Per model: predictions kept, windows it never answered.
    pub models: Vec<(String, usize, usize)>,
    pub client_received: u64,
    pub kills: Vec<Kill>,
    pub latency: Vec<Minute>,
    pub memory: Vec<Memory>,
}

fn pipeline(b: &SoakBench, port: u16) -> String {
    format!(
        r#"site = "soak{port}"
[bus]
mode = "client"
listen = []
connect = ["tcp/127.0.0.1:{port}"]

[[sources]]
id = "sim"
type = "simulate"
output = "position"
kind = "linear"
vehicles = {vehicles}
rate = {rate}
seed = {seed}

[[stages]]
id = "window"
type = "window"
input = "position"
output = "window"
dt = 1.0
max_gap = 1.5

[[stages]]
id = "cv"
type = "cv"
input = "window"
output = "prediction/cv"

[[stages]]
id = "gmr"
type = "gmr"
input = "window"
output = "prediction/gmr"
model = {gmr:?}
samples = 0

[[sinks]]
id = "parquet"
type = "parquet"
inputs = ["position", "window", "prediction/cv", "prediction/gmr"]
dir = "parquet"
max_age = 60
"#,
        vehicles = b.vehicles,
        rate = b.rate,
        seed = b.seed,
        gmr = b
            .root
            .join("models/gmr-linear/gmr.json")
            .display()
            .to_string(),
    )
}

fn rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

struct Proc {
    name: String,
    child: Child,
    started_s: f64,
    rss: Vec<(f64, u64)>,
}

fn memory(p: &Proc, ended_s: f64) -> Memory {
    let peak_kb = p.rss.iter().map(|r| r.1).max().unwrap_or(0);
    let two_min_in = p.started_s + 120.0;
    let at_2min = p.rss.iter().find(|r| r.0 >= two_min_in);
    let last = p.rss.last();
    let growth_pct = match (at_2min, last) {
        (Some(a), Some(l)) if l.0 > a.0 && a.1 > 0 => Some((l.1 as f64 / a.1 as f64 - 1.0) * 100.0),
        _ => None,
    };
    let at_2min_kb = at_2min.map(|r| r.1);
    let last_kb = last.map_or(0, |r| r.1);
    Memory {
        process: p.name.clone(),
        started_s: p.started_s,
        ended_s,
        rss: p.rss.clone(),
        peak_kb,
        at_2min_kb,
        last_kb,
        growth_pct,
    }
}

pub fn run(b: &SoakBench) -> Result<SoakResult, ProcessBenchError> {
    if b.out.exists() {
        std::fs::remove_dir_all(&b.out)?;
    }
    std::fs::create_dir_all(&b.out)?;
    let out = std::fs::canonicalize(&b.out)?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let file = out.join("soak.toml");
    std::fs::write(&file, pipeline(b, port))?;
    let log = |name: &str| -> Result<std::fs::File, std::io::Error> {
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(out.join(format!("{name}.log")))
    };
    let t0 = Instant::now();
    let now_s = || t0.elapsed().as_secs_f64();
    let spawn = |name: &str| -> Result<Proc, ProcessBenchError> {
        let mut c = Command::new(&b.exe);
        if name == "router" {
            c.args(["router", "--listen", &format!("tcp/127.0.0.1:{port}")])
                .current_dir(&b.root);
        } else {
            c.args(["stage", name, "--pipeline"])
                .arg(&file)
                .arg("--summary-json")
                .arg(out.join(format!("{name}.summary.json")));
        }
        let child = c.stdout(Stdio::null()).stderr(log(name)?).spawn()?;
        Ok(Proc {
            name: name.to_string(),
            child,
            started_s: t0.elapsed().as_secs_f64(),
            rss: Vec::new(),
        })
    };
    let mut live: Vec<Proc> = vec![spawn("router")?];
    // The slow application, a client of the router.
    let client = ZenohBus::open(
        &BusConfig {
            mode: Mode::Client,
            listen: vec![],
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            ..BusConfig::default()
        },
        &format!("soak{port}"),
    )?;
    let received = Arc::new(AtomicU64::new(0));
    let (got, delay) = (received.clone(), b.delay);
    let key = format!("touchdown/soak{port}/prediction/**");
    let sub = client
        .session()
        .declare_subscriber(key.clone())
        .callback(move |_| {
            got.fetch_add(1, Ordering::Relaxed);
            std::thread::sleep(delay);
        })
        .wait()
        .map_err(|e| BusError::Declare {
            what: "slow application",
            key,
            source: e,
        })?;
    for c in COMPONENTS {
        live.push(spawn(c)?);
    }
    let mut ended: Vec<Memory> = Vec::new();
    let mut kills = Vec::new();
    let mut kill_times = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(b.seed);
    let total = b.minutes * 60.0;
    let mut next_kill = b.kill_every;
    let mut next_sample = 0.0;
    while now_s() < total {
        let t = now_s();
        if t >= next_sample {
            for p in live.iter_mut() {
                if let Some(kb) = rss_kb(p.child.id()) {
                    p.rss.push((t, kb));
                }
            }
            next_sample += SAMPLE_EVERY.as_secs_f64();
        }
        if t >= next_kill {
            let stage = KILLABLE[rng.random_range(0..KILLABLE.len())];
            if let Some(i) = live.iter().position(|p| p.name == stage) {
                let mut p = live.swap_remove(i);
                let at = now_ns();
                p.child.kill()?;
                p.child.wait()?;
                ended.push(memory(&p, now_s()));
                tracing::info!(stage, at_s = t, "killed; starting it again");
                kills.push(Kill {
                    at_s: t,
                    stage: stage.to_string(),
                    back_after_s: None,
                });
                kill_times.push(at);
                live.push(spawn(stage)?);
            }
            next_kill += b.kill_every;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    // Stop the source: it ends its stream, and everything drains.
    if let Some(sim) = live.iter().find(|p| p.name == "sim") {
        terminate(&sim.child)?;
    }
    let drain_until = Instant::now() + Duration::from_secs(180);
    for p in live.iter_mut().filter(|p| p.name != "router") {
        loop {
            if let Some(st) = p.child.try_wait()? {
                if !st.success() {
                    return Err(ProcessBenchError::Run(format!(
                        "{} exited with {st}; see {}",
                        p.name,
                        out.join(format!("{}.log", p.name)).display()
                    )));
                }
                break;
            }
            if Instant::now() >= drain_until {
                return Err(ProcessBenchError::Run(format!("{} did not end", p.name)));
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    let seconds = now_s();
    drop(sub);
    client.close();
    for mut p in live {
        if p.name == "router" {
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
        ended.push(memory(&p, seconds));
    }

    let sent_positions = summary_sent(&out.join("sim.summary.json"))?;
    let dir = out.join("parquet");
    let positions: Vec<Position> = read_table(&dir)?;
    let windows: Vec<Window> = read_table(&dir)?;
    let predictions: Vec<Prediction> = read_table(&dir)?;
    let r = report::compute(&dir, 0)?;
    // When each killed stage produced again.
    let mut made: BTreeMap<&str, Vec<i64>> = BTreeMap::new();
    made.insert("window", windows.iter().map(|w| w.created_ns).collect());
    for p in &predictions {
        made.entry(p.model.as_str())
            .or_default()
            .push(p.predicted_ns);
    }
    for v in made.values_mut() {
        v.sort_unstable();
    }
    for (k, &at) in kills.iter_mut().zip(&kill_times) {
        k.back_after_s = made.get(k.stage.as_str()).and_then(|v| {
            let i = v.partition_point(|&s| s <= at);
            v.get(i).map(|&s| (s - at) as f64 / 1e9)
        });
    }
    let start_ns = predictions
        .iter()
        .map(|p| p.predicted_ns)
        .min()
        .unwrap_or(0);
    let mut per_minute: BTreeMap<(usize, String), Vec<f64>> = BTreeMap::new();
    for p in &predictions {
        let minute = ((p.predicted_ns - start_ns) / 60_000_000_000) as usize;
        per_minute
            .entry((minute, p.model.clone()))
            .or_default()
            .push((p.predicted_ns - p.window_created_ns) as f64 / 1e6);
    }
    let latency = per_minute
        .into_iter()
        .map(|((minute, model), mut v)| {
            v.sort_by(f64::total_cmp);
            Minute {
                minute,
                model,
                predictions: v.len(),
                p50_ms: percentile(&v, 0.5),
                p99_ms: percentile(&v, 0.99),
            }
        })
        .collect();
    ended.sort_by(|a, b| {
        a.process
            .cmp(&b.process)
            .then(a.started_s.total_cmp(&b.started_s))
    });
    Ok(SoakResult {
        seconds,
        sent_positions,
        kept_positions: positions.len(),
        losses: r.losses.clone(),
        windows: windows.len(),
        models: r
            .models
            .iter()
            .map(|m| (m.model.clone(), m.predictions, m.unanswered))
            .collect(),
        client_received: received.load(Ordering::Relaxed),
        kills,
        latency,
        memory: ended,
    })
}

/// The source's `sent` counter from its `--summary-json`.
fn summary_sent(path: &Path) -> Result<u64, ProcessBenchError> {
    let text = std::fs::read_to_string(path)?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| ProcessBenchError::Run(format!("{}: {e}", path.display())))?;
    v.as_array()
        .and_then(|a| a.first())
        .and_then(|c| c["counters"]["sent"].as_u64())
        .ok_or_else(|| ProcessBenchError::Run(format!("{}: no sent counter", path.display())))
}

/// Sends SIGTERM to `child` (its own clean end: a source ends its stream); `std` only kills.
fn terminate(child: &std::process::Child) -> Result<(), ProcessBenchError> {
    let pid = libc::pid_t::try_from(child.id())
        .map_err(|_| ProcessBenchError::Run(format!("pid {} out of range", child.id())))?;
    // SAFETY: kill(2) takes any pid and signal number; it touches no memory of ours.
    if unsafe { libc::kill(pid, libc::SIGTERM) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error().into())
    }
}
