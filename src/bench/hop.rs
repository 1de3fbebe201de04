//! `touchdown bench hop`: one bus hop between two processes on one host, touchdown's beside the
//! transport's own minimal publish/subscribe loop, measured in the same run so the overhead that
//! is ours is a printed ratio.
//!
//! For each transport (iceoryx2, zenoh peer to peer over TCP on loopback) and each load (vehicles
//! × 10 windows/s, paced evenly), a child process (`touchdown bench hop-peer`) publishes windows
//! and this process receives them; latency = receive time − the send time the child stamped in
//! the message (one host, one clock). The two paths, interleaved load by load:
//! - **touchdown**: [`Bus::output`] → [`Bus::subscribe`] into a component's queue, as a stage's
//!   input: credit and back-pressure, and zenoh's JSON (iceoryx2's fixed layout), decoded here;
//! - **raw**: the transport alone, the same bytes (the window's JSON on zenoh, its shared-memory
//!   size on iceoryx2) with the stamp in front: a zenoh publisher and callback subscriber, an
//!   iceoryx2 publisher, notifier, listener and subscriber; nothing decoded.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use serde::Serialize;
use zenoh::Wait;

use crate::bench::percentile;
use crate::bus::iceoryx2::{Iceoryx2Bus, ShmConfig};
use crate::bus::zenoh::ZenohBus;
use crate::bus::{Bus, BusConfig, BusError, Delivery, Topic};
use crate::core::msg::{HORIZON, Message, Outgoing, Window, now_ns};

#[derive(Debug, thiserror::Error)]
pub enum HopError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("{what}: {why}")]
    Transport { what: &'static str, why: String },
    #[error("{0}")]
    Run(String),
}

fn tr(what: &'static str) -> impl FnOnce(Box<dyn std::error::Error + Send + Sync>) -> HopError {
    move |e| HopError::Transport {
        what,
        why: e.to_string(),
    }
}

/// The transports a hop is measured on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum HopTransport {
    /// Shared memory between the two processes.
    Iceoryx2,
    /// zenoh peers over TCP on 127.0.0.1.
    Zenoh,
}

/// Whose code the hop runs through.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum HopPath {
    /// touchdown's bus, as between two stages.
    Touchdown,
    /// The transport's own minimal loop.
    Raw,
}

pub struct HopBench {
    pub exe: PathBuf,
    pub vehicles: Vec<u32>,
    pub seconds: f64,
    pub hz: f64,
    pub transports: Vec<HopTransport>,
}

#[derive(Debug, Clone, Serialize)]
pub struct HopRow {
    pub transport: HopTransport,
    pub path: HopPath,
    pub vehicles: u32,
    pub sent: u64,
    pub received: u64,
    pub median_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

/// The child's instructions (`touchdown bench hop-peer`).
#[derive(Debug, Clone)]
pub struct Peer {
    pub transport: HopTransport,
    pub path: HopPath,
    /// zenoh endpoint to connect to; iceoryx2: unused.
    pub endpoint: String,
    pub site: String,
    pub rate: f64,
    pub count: u64,
}

const PRODUCER: &str = "hop-src";
const CONSUMER: &str = "hop-sink";
const WAIT: Duration = Duration::from_secs(30);

fn window(vehicle: &str, seq: u64) -> Window {
    Window {
        site: "hop".into(),
        vehicle: vehicle.into(),
        frame: "site-enu".into(),
        dt: 0.1,
        max_gap: 0.5,
        points: [[1.25, -0.5, 0.75]; HORIZON],
        t_last_ns: seq as i64,
        seq,
        track: 0,
        created_ns: 0,
    }
}

/// The raw loop's bytes: the send time, then a payload as large as touchdown's message.
fn raw_bytes(transport: HopTransport) -> Vec<u8> {
    let size = match transport {
        HopTransport::Zenoh => window("v0000", 0).encode().len(),
        HopTransport::Iceoryx2 => {
            std::mem::size_of::<crate::bus::shm_payload::WindowShm>()
                + std::mem::size_of::<crate::bus::shm_payload::Frame>()
        }
    };
    vec![7u8; 8 + size]
}

fn raw_key(site: &str) -> String {
    format!("touchdown-hop/{site}/raw")
}

fn zenoh_cfg(listen: Vec<String>, connect: Vec<String>) -> BusConfig {
    BusConfig {
        listen,
        connect,
        ..BusConfig::default()
    }
}

fn shm_cfg() -> ShmConfig {
    ShmConfig {
        buffer: 1024,
        ..ShmConfig::default()
    }
}

/// Sends `count` messages at `rate` a second, evenly spaced, catching up when behind; `send`
/// gets the message number and its vehicle.
fn paced(
    rate: f64,
    count: u64,
    mut send: impl FnMut(u64, &str) -> Result<(), HopError>,
) -> Result<(), HopError> {
    let vehicles: Vec<String> = (0..1000).map(|i| format!("v{i:04}")).collect();
    let start = Instant::now();
    for n in 0..count {
        let due = start + Duration::from_secs_f64(n as f64 / rate);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        send(n, &vehicles[n as usize % vehicles.len()])?;
    }
    Ok(())
}

/// The child: publishes as told, then ends.
pub fn run_peer(p: &Peer) -> Result<(), HopError> {
    match (p.transport, p.path) {
        (t, HopPath::Touchdown) => {
            let bus: Box<dyn Bus> = match t {
                HopTransport::Zenoh => Box::new(ZenohBus::open(
                    &zenoh_cfg(vec![], vec![p.endpoint.clone()]),
                    &p.site,
                )?),
                HopTransport::Iceoryx2 => {
                    Box::new(Iceoryx2Bus::open(&shm_cfg(), &p.site, PRODUCER)?)
                }
            };
            let consumers = BTreeSet::from([CONSUMER.to_string()]);
            bus.await_alive(&consumers, WAIT)?;
            bus.await_routes(&Topic::Window, PRODUCER, &consumers, WAIT)?;
            let receipts = bus.receipts(PRODUCER, consumers.clone())?;
            let mut out = bus.output(&Topic::Window, PRODUCER, &consumers)?;
            paced(p.rate, p.count, |n, v| {
                let mut w = window(v, n);
                w.created_ns = now_ns();
                Ok(out.put(v, Outgoing::Window(&w))?)
            })?;
            out.end(PRODUCER)?;
            let missing = receipts.wait(WAIT);
            bus.close();
            if missing.is_empty() {
                Ok(())
            } else {
                Err(HopError::Run(format!("no receipt from {missing:?}")))
            }
        }
        (HopTransport::Zenoh, HopPath::Raw) => {
            let bus = ZenohBus::open(&zenoh_cfg(vec![], vec![p.endpoint.clone()]), &p.site)?;
            let s = bus.session();
            let publisher = s
                .declare_publisher(raw_key(&p.site))
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .map_err(tr("zenoh publisher"))?;
            let deadline = Instant::now() + WAIT;
            while !publisher
                .matching_status()
                .wait()
                .map_err(tr("matching status"))?
                .matching()
            {
                if Instant::now() > deadline {
                    return Err(HopError::Run("no raw zenoh subscriber".into()));
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let mut bytes = raw_bytes(HopTransport::Zenoh);
            paced(p.rate, p.count, |_, _| {
                bytes[..8].copy_from_slice(&now_ns().to_le_bytes());
                publisher.put(bytes.clone()).wait().map_err(tr("zenoh put"))
            })?;
            // The end: an empty sample.
            publisher
                .put(Vec::<u8>::new())
                .wait()
                .map_err(tr("zenoh put"))?;
            std::thread::sleep(Duration::from_millis(200));
            bus.close();
            Ok(())
        }
        (HopTransport::Iceoryx2, HopPath::Raw) => {
            let node = NodeBuilder::new()
                .config(&iceoryx2::config::Config::default())
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .create::<ipc_threadsafe::Service>()
                .map_err(|e| tr("iceoryx2 node")(e.into()))?;
            let (data, event) = raw_services(&node, &p.site)?;
            let bytes = raw_bytes(HopTransport::Iceoryx2);
            let publisher = data
                .publisher_builder()
                .initial_max_slice_len(bytes.len())
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .create()
                .map_err(|e| tr("iceoryx2 publisher")(e.into()))?;
            let notifier = event
                .notifier_builder()
                .create()
                .map_err(|e| tr("iceoryx2 notifier")(e.into()))?;
            let deadline = Instant::now() + WAIT;
            while data.dynamic_config().number_of_subscribers() == 0 {
                if Instant::now() > deadline {
                    return Err(HopError::Run("no raw iceoryx2 subscriber".into()));
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let mut bytes = bytes;
            let send = |b: &[u8]| -> Result<(), HopError> {
                let sample = publisher
                    .loan_slice_uninit(b.len())
                    .map_err(|e| tr("iceoryx2 loan")(e.into()))?;
                sample
                    .write_from_slice(b)
                    .send()
                    .map_err(|e| tr("iceoryx2 send")(e.into()))?;
                notifier
                    .notify()
                    .map_err(|e| tr("iceoryx2 notify")(e.into()))?;
                Ok(())
            };
            paced(p.rate, p.count, |_, _| {
                bytes[..8].copy_from_slice(&now_ns().to_le_bytes());
                send(&bytes)
            })?;
            send(&[0u8; 8])?;
            // Stay until the subscriber has taken the end (its buffer is ours while we live).
            let deadline = Instant::now() + WAIT;
            while data.dynamic_config().number_of_subscribers() > 0 && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(10));
            }
            Ok(())
        }
    }
}

type RawData = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc_threadsafe::Service,
    [u8],
    (),
>;
type RawEvent = iceoryx2::service::port_factory::event::PortFactory<ipc_threadsafe::Service>;

fn raw_services(
    node: &Node<ipc_threadsafe::Service>,
    site: &str,
) -> Result<(RawData, RawEvent), HopError> {
    let name = |k: String| ServiceName::new(&k).map_err(|e| tr("iceoryx2 service name")(e.into()));
    let data = node
        .service_builder(&name(raw_key(site))?)
        .publish_subscribe::<[u8]>()
        .enable_safe_overflow(false)
        .subscriber_max_buffer_size(1024)
        .history_size(0)
        .open_or_create()
        .map_err(|e| tr("iceoryx2 service")(e.into()))?;
    let event = node
        .service_builder(&name(format!("{}/wake", raw_key(site)))?)
        .event()
        .open_or_create()
        .map_err(|e| tr("iceoryx2 event service")(e.into()))?;
    Ok((data, event))
}

struct PeerProcess(Child);

impl Drop for PeerProcess {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_peer(b: &HopBench, p: &Peer) -> Result<PeerProcess, HopError> {
    let t = match p.transport {
        HopTransport::Zenoh => "zenoh",
        HopTransport::Iceoryx2 => "iceoryx2",
    };
    let path = match p.path {
        HopPath::Touchdown => "touchdown",
        HopPath::Raw => "raw",
    };
    let child = Command::new(&b.exe)
        .args(["bench", "hop-peer", "--transport", t, "--path", path])
        .args(["--endpoint", &p.endpoint, "--site", &p.site])
        .args([
            "--rate",
            &p.rate.to_string(),
            "--count",
            &p.count.to_string(),
        ])
        .env("TOUCHDOWN_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()?;
    Ok(PeerProcess(child))
}

/// Latencies of one (transport, path, load), in µs, and how many arrived.
fn measure(b: &HopBench, p: &Peer) -> Result<Vec<f64>, HopError> {
    let expected = p.count;
    let lat: Arc<Mutex<Vec<f64>>> = Arc::new(Mutex::new(Vec::with_capacity(expected as usize)));
    let ended = |peer: &mut PeerProcess| -> Result<(), HopError> {
        let st = peer.0.wait()?;
        if st.success() {
            Ok(())
        } else {
            Err(HopError::Run(format!("the publisher process failed: {st}")))
        }
    };
    match (p.transport, p.path) {
        (t, HopPath::Touchdown) => {
            let bus: Box<dyn Bus> = match t {
                HopTransport::Zenoh => Box::new(ZenohBus::open(
                    &zenoh_cfg(vec![p.endpoint.clone()], vec![]),
                    &p.site,
                )?),
                HopTransport::Iceoryx2 => {
                    Box::new(Iceoryx2Bus::open(&shm_cfg(), &p.site, CONSUMER)?)
                }
            };
            let (tx, rx) = flume::bounded(1024);
            let _sub = bus.subscribe(&Topic::Window, CONSUMER, 0, tx)?;
            let _alive = bus.announce(CONSUMER)?;
            let mut peer = spawn_peer(b, p)?;
            let mut got = lat.lock().unwrap_or_else(|e| e.into_inner());
            loop {
                match rx.recv_timeout(WAIT) {
                    Ok(Delivery::Data { payload, .. }) => {
                        let w: Window =
                            payload.decode().map_err(|e| HopError::Run(e.to_string()))?;
                        got.push((now_ns() - w.created_ns) as f64 / 1e3);
                    }
                    Ok(Delivery::End { .. }) => break,
                    Err(_) => return Err(HopError::Run("the publisher went quiet".into())),
                }
            }
            drop(got);
            ended(&mut peer)?;
            bus.close();
        }
        (HopTransport::Zenoh, HopPath::Raw) => {
            let bus = ZenohBus::open(&zenoh_cfg(vec![p.endpoint.clone()], vec![]), &p.site)?;
            let (done_tx, done_rx) = flume::bounded::<()>(1);
            let l = lat.clone();
            let _sub = bus
                .session()
                .declare_subscriber(raw_key(&p.site))
                .callback(move |s| {
                    let bytes = s.payload().to_bytes();
                    if bytes.len() < 8 {
                        let _ = done_tx.try_send(());
                        return;
                    }
                    let mut stamp = [0u8; 8];
                    stamp.copy_from_slice(&bytes[..8]);
                    let us = (now_ns() - i64::from_le_bytes(stamp)) as f64 / 1e3;
                    l.lock().unwrap_or_else(|e| e.into_inner()).push(us);
                })
                .wait()
                .map_err(tr("zenoh subscriber"))?;
            let mut peer = spawn_peer(b, p)?;
            done_rx
                .recv_timeout(WAIT + Duration::from_secs_f64(expected as f64 / p.rate))
                .map_err(|_| HopError::Run("no end from the raw zenoh publisher".into()))?;
            ended(&mut peer)?;
            bus.close();
        }
        (HopTransport::Iceoryx2, HopPath::Raw) => {
            let node = NodeBuilder::new()
                .config(&iceoryx2::config::Config::default())
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .create::<ipc_threadsafe::Service>()
                .map_err(|e| tr("iceoryx2 node")(e.into()))?;
            let (data, event) = raw_services(&node, &p.site)?;
            let subscriber = data
                .subscriber_builder()
                .create()
                .map_err(|e| tr("iceoryx2 subscriber")(e.into()))?;
            let listener = event
                .listener_builder()
                .create()
                .map_err(|e| tr("iceoryx2 listener")(e.into()))?;
            let mut peer = spawn_peer(b, p)?;
            let mut got = lat.lock().unwrap_or_else(|e| e.into_inner());
            let deadline =
                Instant::now() + WAIT + Duration::from_secs_f64(expected as f64 / p.rate);
            'recv: loop {
                while let Some(sample) = subscriber
                    .receive()
                    .map_err(|e| tr("iceoryx2 receive")(e.into()))?
                {
                    let bytes = sample.payload();
                    if bytes.len() <= 8 {
                        break 'recv;
                    }
                    let mut stamp = [0u8; 8];
                    stamp.copy_from_slice(&bytes[..8]);
                    got.push((now_ns() - i64::from_le_bytes(stamp)) as f64 / 1e3);
                }
                if Instant::now() > deadline {
                    return Err(HopError::Run(
                        "no end from the raw iceoryx2 publisher".into(),
                    ));
                }
                listener
                    .timed_wait(|_| {}, Duration::from_millis(100))
                    .map_err(|e| tr("iceoryx2 wait")(e.into()))?;
            }
            drop(got);
            drop(subscriber);
            ended(&mut peer)?;
        }
    }
    let v = lat.lock().unwrap_or_else(|e| e.into_inner()).clone();
    Ok(v)
}

/// Every (transport, load), raw then touchdown, each in a publisher process of its own.
pub fn run(b: &HopBench) -> Result<Vec<HopRow>, HopError> {
    if b.seconds <= 0.0 || b.hz <= 0.0 || b.vehicles.contains(&0) {
        return Err(HopError::Run(
            "--seconds, --hz and --vehicles must be > 0".into(),
        ));
    }
    let mut rows = Vec::new();
    for &t in &b.transports {
        for &v in &b.vehicles {
            for path in [HopPath::Raw, HopPath::Touchdown] {
                let port = std::net::TcpListener::bind("127.0.0.1:0")?
                    .local_addr()?
                    .port();
                let rate = f64::from(v) * b.hz;
                let p = Peer {
                    transport: t,
                    path,
                    endpoint: format!("tcp/127.0.0.1:{port}"),
                    site: format!("hop{}x{port}", std::process::id()),
                    rate,
                    count: (rate * b.seconds).round().max(1.0) as u64,
                };
                let mut lat = measure(b, &p)?;
                lat.sort_by(f64::total_cmp);
                rows.push(HopRow {
                    transport: t,
                    path,
                    vehicles: v,
                    sent: p.count,
                    received: lat.len() as u64,
                    median_us: percentile(&lat, 0.5),
                    p99_us: percentile(&lat, 0.99),
                    max_us: lat.last().copied().unwrap_or(f64::NAN),
                });
            }
        }
    }
    Ok(rows)
}
