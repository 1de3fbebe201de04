//! `touchdown bench bus`: window-to-prediction latency between two processes on one host, over
//! iceoryx2 and over zenoh (peer to peer, through a `touchdown router` process over TCP, and
//! through it over mutual TLS with a password), side by side in one run.
//!
//! For each transport a real `touchdown stage cv` process runs from a generated pipeline; this
//! process plays its window stage (publishing windows, each stamped with its send time) and
//! its sink (receiving the predictions). Latency is receive time − the window's `created_ns`,
//! which the cv stage copies into its prediction: both ends are in this process, on one clock.
//! Phases, in order: idle (the stage waits for data: its CPU), each paced load (vehicles × 10 Hz
//! windows), then a flood (as fast as back-pressure lets the producer go: the largest rate
//! the link sustains, and nothing may be lost). CPU is the stage process's (from
//! `/proc/<pid>/stat`) and this process's (producer and consumer together).

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::bench::percentile;
use crate::bus::iceoryx2::{Iceoryx2Bus, ShmConfig};
use crate::bus::zenoh::ZenohBus;
use crate::bus::{Bus, BusConfig, BusError, Delivery, Topic, Transport};
use crate::core::msg::{Outgoing, Prediction, Window, now_ns};

#[derive(Debug, thiserror::Error)]
pub enum BusBenchError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("{0}")]
    Run(String),
}

/// One phase of one transport.
#[derive(Debug, Clone, Serialize)]
pub struct BusBenchRow {
    pub transport: String,
    pub phase: String,
    pub vehicles: u32,
    pub target_hz: f64,
    pub sent: u64,
    pub received: u64,
    pub achieved_hz: f64,
    /// Seconds the producer took to send (it waits under back-pressure).
    pub send_seconds: f64,
    pub median_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// Cores the stage process used during the phase.
    pub stage_cpu: f64,
    /// Cores this process (producer and consumer) used during the phase.
    pub client_cpu: f64,
    /// Cores the router process used during the phase (links through a router).
    pub router_cpu: f64,
}

/// How the two processes are linked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Link {
    /// iceoryx2 shared memory.
    Iceoryx2,
    /// zenoh peers, TCP on loopback.
    Zenoh,
    /// zenoh clients of a `touchdown router` process, TCP.
    ZenohRouter,
    /// The same over mutual TLS with user/password (`ops/zenoh/make-certs`' certificates).
    ZenohRouterTls,
}

impl Link {
    pub fn name(self) -> &'static str {
        match self {
            Link::Iceoryx2 => "iceoryx2",
            Link::Zenoh => "zenoh",
            Link::ZenohRouter => "zenoh-router",
            Link::ZenohRouterTls => "zenoh-router-tls",
        }
    }
}

/// What to run.
#[derive(Debug, Clone)]
pub struct BusBench {
    /// The touchdown binary to run the cv stage with.
    pub exe: PathBuf,
    /// Where the generated pipelines and the stage logs go.
    pub dir: PathBuf,
    /// `ops/zenoh/make-certs`, which makes the TLS link's test certificates.
    pub make_certs: PathBuf,
    /// Paced loads: vehicles, each windowing at 10 Hz.
    pub loads: Vec<u32>,
    pub seconds: f64,
    pub idle_seconds: f64,
    /// Windows of the flood phase.
    pub flood: u64,
    /// Subscriber buffer of the iceoryx2 services, and zenoh's component queues.
    pub buffer: usize,
    /// The links, in order.
    pub links: Vec<Link>,
}

/// CPU seconds of a process so far, from `/proc/<pid>/stat` (utime + stime).
fn proc_cpu(pid: u32) -> Result<f64, BusBenchError> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    // Fields after the command (which may hold spaces), from its closing parenthesis.
    let rest = stat
        .rsplit_once(')')
        .map(|(_, r)| r)
        .ok_or_else(|| BusBenchError::Run(format!("unreadable /proc/{pid}/stat")))?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // utime and stime are fields 14 and 15 of stat, 12 and 13 after the command.
    Ok((ticks(11) + ticks(12)) / clock_ticks())
}

/// Clock ticks per second of `/proc` times (USER_HZ: 100 on Linux).
fn clock_ticks() -> f64 {
    100.0
}

fn own_cpu() -> f64 {
    cpu_time::ProcessTime::now().as_duration().as_secs_f64()
}

fn pipeline_text(site: &str, transport: Transport, buffer: usize, bus: &str) -> String {
    format!(
        r#"site = "{site}"
[bus]
listen = []
local = "{transport}"
queue = {buffer}
stats_every = 0
{bus}
[bus.iceoryx2]
buffer = {buffer}
[[sources]]
id = "src"
type = "simulate"
output = "position"
kind = "linear"
[[stages]]
id = "win"
type = "window"
input = "position"
output = "window"
dt = 0.1
max_gap = 0.5
[[stages]]
id = "cv"
type = "cv"
input = "window"
output = "prediction/cv"
[[sinks]]
id = "sink"
type = "parquet"
inputs = ["prediction/cv"]
dir = "unused"
"#
    )
}

struct Stage {
    child: Child,
}

/// A router for the benchmark's two processes: TLS (with mutual authentication and usrpwd,
/// no access control) when `certs` is given.
fn router_config(
    dir: &std::path::Path,
    certs: Option<&std::path::Path>,
) -> Result<PathBuf, BusBenchError> {
    let tls = match certs {
        None => String::new(),
        Some(c) => format!(
            r#"transport: {{ link: {{ protocols: ["tls"], tls: {{ root_ca_certificate: "{0}/ca.pem", listen_certificate: "{0}/router.pem", listen_private_key: "{0}/router.key", enable_mtls: true }} }}, auth: {{ usrpwd: {{ dictionary_file: "{0}/users.txt" }} }} }},"#,
            c.display()
        ),
    };
    let path = dir.join(if certs.is_some() {
        "router-tls.json5"
    } else {
        "router.json5"
    });
    std::fs::write(
        &path,
        format!(
            "{{ mode: \"router\", scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }}, {tls} }}\n"
        ),
    )?;
    Ok(path)
}

/// The test CA and certificates of `make_certs` (`ops/zenoh/make-certs`), made once in
/// `dir/certs`.
fn certs(dir: &std::path::Path, make_certs: &std::path::Path) -> Result<PathBuf, BusBenchError> {
    let c = dir.join("certs");
    if !c.join("ca.pem").is_file() {
        let st = Command::new(make_certs)
            .arg(&c)
            .stdout(Stdio::null())
            .status()
            .map_err(|e| BusBenchError::Run(format!("cannot run {}: {e}", make_certs.display())))?;
        if !st.success() {
            return Err(BusBenchError::Run(format!(
                "{} {} failed",
                make_certs.display(),
                c.display()
            )));
        }
    }
    Ok(c)
}

impl Drop for Stage {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

fn window(vehicle: &str, seq: u64) -> Window {
    let t = seq as f64 * 0.1;
    Window {
        site: String::new(),
        vehicle: vehicle.to_string(),
        frame: "site-enu".into(),
        dt: 0.1,
        max_gap: 0.5,
        points: std::array::from_fn(|k| [t + k as f64 * 0.1, 0.0, 10.0]),
        t_last_ns: (seq as i64) * 100_000_000,
        seq,
        track: 0,
        created_ns: now_ns(),
    }
}

/// Runs every phase over one link.
pub fn run_transport(b: &BusBench, link: Link) -> Result<Vec<BusBenchRow>, BusBenchError> {
    std::fs::create_dir_all(&b.dir)?;
    let free = || -> Result<u16, BusBenchError> {
        Ok(std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port())
    };
    let port = free()?;
    let name = link.name();
    let transport = if link == Link::Iceoryx2 {
        Transport::Iceoryx2
    } else {
        Transport::Zenoh
    };
    let site = format!("bench{}{port}", std::process::id());
    let certs = match link {
        Link::ZenohRouterTls => Some(certs(&b.dir, &b.make_certs)?.canonicalize()?),
        _ => None,
    };
    // Through a router: its own process; the stage and this process are its clients.
    let (router, endpoint, stage_bus) = match link {
        Link::ZenohRouter | Link::ZenohRouterTls => {
            let scheme = if certs.is_some() { "tls" } else { "tcp" };
            let ep = format!("{scheme}/127.0.0.1:{port}");
            let config = router_config(&b.dir, certs.as_deref())?;
            let log = std::fs::File::create(b.dir.join(format!("bus-{name}-router.log")))?;
            let child = Command::new(&b.exe)
                .args(["router", "--config"])
                .arg(&config)
                .args(["--listen", &ep])
                .stdout(Stdio::null())
                .stderr(log)
                .spawn()?;
            let mut bus = format!("mode = \"client\"\nconnect = [\"{ep}\"]\n");
            if let Some(c) = &certs {
                bus.push_str(&format!(
                    "certs = \"{}\"\nidentity = \"edge\"\n",
                    c.display()
                ));
            }
            (Some(Stage { child }), ep, bus)
        }
        _ => (None, format!("tcp/127.0.0.1:{port}"), String::new()),
    };
    let pipeline = b.dir.join(format!("bus-{name}.toml"));
    std::fs::write(
        &pipeline,
        pipeline_text(&site, transport, b.buffer, &stage_bus),
    )?;
    let log = std::fs::File::create(b.dir.join(format!("bus-{name}-cv.log")))?;
    let mut cmd = Command::new(&b.exe);
    cmd.args(["stage", "cv", "--pipeline"]).arg(&pipeline);
    if router.is_none() {
        cmd.args(["--listen", &endpoint]);
    }
    let child = cmd
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()?;
    let stage = Stage { child };
    let pid = stage.child.id();
    let router_pid = router.as_ref().map(|r| r.child.id());
    let router_cpu = || -> Result<f64, BusBenchError> { router_pid.map_or(Ok(f64::NAN), proc_cpu) };

    let bus: Box<dyn Bus> = match link {
        Link::Zenoh | Link::ZenohRouter | Link::ZenohRouterTls => Box::new(ZenohBus::open(
            &BusConfig {
                mode: if router.is_some() {
                    crate::bus::Mode::Client
                } else {
                    crate::bus::Mode::Peer
                },
                listen: Vec::new(),
                connect: vec![endpoint],
                queue: b.buffer,
                certs: certs.clone(),
                identity: certs.as_ref().map(|_| "storage".to_string()),
                ..BusConfig::default()
            },
            &site,
        )?),
        Link::Iceoryx2 => Box::new(Iceoryx2Bus::open(
            &ShmConfig {
                buffer: b.buffer,
                ..ShmConfig::default()
            },
            &site,
            "bench",
        )?),
    };
    let out = Topic::Prediction { model: "cv".into() };
    let (tx, rx) = flume::bounded(b.buffer);
    let _sub = bus.subscribe(&out, "sink", 0, tx)?;
    let _alive = bus.announce("sink")?;
    let wait = Duration::from_secs(60);
    let cv = BTreeSet::from(["cv".to_string()]);
    let started = bus
        .await_alive(&cv, wait)
        .and_then(|()| bus.await_routes(&Topic::Window, "win", &cv, wait));
    if let Err(e) = started {
        return Err(BusBenchError::Run(format!(
            "{e} (the stage's log: {})",
            b.dir.join(format!("bus-{name}-cv.log")).display()
        )));
    }
    let mut publisher = bus.output(&Topic::Window, "win", &cv)?;
    let mut rows = Vec::new();

    // Idle: the stage waits for data (its routes to the sink checked, nothing sent).
    let (c0, t0) = (proc_cpu(pid)?, Instant::now());
    std::thread::sleep(Duration::from_secs_f64(b.idle_seconds));
    let idle = (proc_cpu(pid)? - c0) / t0.elapsed().as_secs_f64();
    rows.push(BusBenchRow {
        transport: name.to_string(),
        phase: "idle".into(),
        vehicles: 0,
        target_hz: 0.0,
        sent: 0,
        received: 0,
        achieved_hz: 0.0,
        send_seconds: 0.0,
        median_us: f64::NAN,
        p99_us: f64::NAN,
        max_us: f64::NAN,
        stage_cpu: idle,
        client_cpu: f64::NAN,
        router_cpu: f64::NAN,
    });

    let mut seq = 0u64;
    let mut phases: Vec<(String, u32, f64, u64)> = b
        .loads
        .iter()
        .map(|v| {
            let hz = f64::from(*v) * 10.0;
            (
                format!("{v} vehicles"),
                *v,
                hz,
                (hz * b.seconds).round() as u64,
            )
        })
        .collect();
    phases.push(("flood".into(), 100, f64::INFINITY, b.flood));
    for (phase, vehicles, hz, n) in phases {
        let names: Vec<String> = (0..vehicles).map(|i| format!("v{i}")).collect();
        let (s0, c0, r0, t0) = (proc_cpu(pid)?, own_cpu(), router_cpu()?, Instant::now());
        let (latencies, sent_secs) = std::thread::scope(|s| {
            let producer = s.spawn(|| -> Result<f64, BusError> {
                let start = Instant::now();
                for i in 0..n {
                    if hz.is_finite() {
                        let due = start + Duration::from_secs_f64(i as f64 / hz);
                        if let Some(w) = due.checked_duration_since(Instant::now()) {
                            std::thread::sleep(w);
                        }
                    }
                    let v = &names[(i % u64::from(vehicles)) as usize];
                    let w = window(v, seq + i / u64::from(vehicles));
                    publisher.put(v, Outgoing::Window(&w))?;
                }
                Ok(start.elapsed().as_secs_f64())
            });
            let mut lat = Vec::with_capacity(n as usize);
            while (lat.len() as u64) < n {
                match rx.recv_timeout(Duration::from_secs(30)) {
                    Ok(Delivery::Data { payload, .. }) => {
                        let p: Prediction = payload
                            .decode()
                            .map_err(|e| BusBenchError::Run(e.to_string()))?;
                        lat.push((now_ns() - p.window_created_ns) as f64 / 1e3);
                    }
                    Ok(Delivery::End { .. }) => break,
                    Err(_) => break,
                }
            }
            let secs = producer
                .join()
                .map_err(|_| BusBenchError::Run("producer panicked".into()))??;
            Ok::<_, BusBenchError>((lat, secs))
        })?;
        let elapsed = t0.elapsed().as_secs_f64();
        let stage_cpu = (proc_cpu(pid)? - s0) / elapsed;
        let client_cpu = (own_cpu() - c0) / elapsed;
        let router_cpu = (router_cpu()? - r0) / elapsed;
        seq += n / u64::from(vehicles) + 1;
        let mut sorted = latencies.clone();
        sorted.sort_by(f64::total_cmp);
        rows.push(BusBenchRow {
            transport: name.to_string(),
            phase,
            vehicles,
            target_hz: hz,
            sent: n,
            received: latencies.len() as u64,
            // Until the last prediction came back: what the link sustained end to end.
            achieved_hz: latencies.len() as f64 / elapsed,
            send_seconds: sent_secs,
            median_us: percentile(&sorted, 0.5),
            p99_us: percentile(&sorted, 0.99),
            max_us: sorted.last().copied().unwrap_or(f64::NAN),
            stage_cpu,
            client_cpu,
            router_cpu,
        });
    }
    // End of stream: the stage ends, confirms, and exits.
    publisher.end("win")?;
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut stage = stage;
    loop {
        if let Some(st) = stage.child.try_wait()? {
            if !st.success() {
                return Err(BusBenchError::Run(format!(
                    "the cv stage exited with {st} (log in {})",
                    b.dir.display()
                )));
            }
            break;
        }
        // Our subscription answers its end of stream while we wait.
        while rx.try_recv().is_ok() {}
        if Instant::now() > deadline {
            return Err(BusBenchError::Run("the cv stage did not end".into()));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(publisher);
    bus.close();
    drop(router);
    Ok(rows)
}

/// Every link of `b`, in order.
pub fn run(b: &BusBench) -> Result<Vec<BusBenchRow>, BusBenchError> {
    let mut rows = Vec::new();
    for link in &b.links {
        rows.extend(run_transport(b, *link)?);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_pick_ranks() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), 51.0);
        assert_eq!(percentile(&v, 0.99), 99.0);
        assert!(percentile(&[], 0.5).is_nan());
    }

    #[test]
    fn the_generated_pipeline_loads() {
        let dir = tempfile::tempdir().unwrap();
        for t in [Transport::Zenoh, Transport::Iceoryx2] {
            let path = dir.path().join("p.toml");
            std::fs::write(&path, pipeline_text("s", t, 64, "")).unwrap();
            let p = crate::pipeline::Pipeline::load(&path, &[]).unwrap();
            assert_eq!(p.transport(&Topic::Window), t);
        }
    }
}
