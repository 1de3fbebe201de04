//! `touchdown bench mavlink`: positions per second the `mavlink` source takes from a loopback
//! UDP socket without loss, and the CPU it uses. Once a probe aircraft's fix has come through
//! (the source is listening), the sender paces LOCAL_POSITION_NED datagrams (one frame each,
//! many aircraft round robin) at each target rate while the source runs on the in-memory bus; lost = sent − published − counted drops (what the kernel's socket
//! buffer dropped, as nothing else may). The source's CPU is the process's minus the sender
//! thread's, so it includes the in-memory bus that takes its output.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion};
use serde::Serialize;

use crate::bus::Bus;
use crate::bus::Topic;
use crate::bus::memory::Hub;
use crate::component::harness::cx;
use crate::component::{BuildError, Component, Io, UpstreamDt};
use crate::formats::mavlink_wire::encode;
use crate::sources::mavlink::MavlinkConfig;
use crate::tools::mavsim::{PositionMessage, position_message};

#[derive(Debug, Clone, Serialize)]
pub struct MavlinkBenchRow {
    pub target_hz: f64,
    pub sent: u64,
    pub send_hz: f64,
    pub published: u64,
    pub dropped: u64,
    pub lost: u64,
    pub cpu_core_fraction: f64,
    pub cpu_us_per_position: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Build(#[from] BuildError),
    #[error(transparent)]
    Bus(#[from] crate::bus::BusError),
}

/// One run at `target_hz` for `seconds`, `aircraft` aircraft round robin.
pub fn run_once(
    target_hz: f64,
    seconds: f64,
    aircraft: u32,
) -> Result<MavlinkBenchRow, BenchError> {
    let port = UdpSocket::bind("127.0.0.1:0")?.local_addr()?.port();
    let cfg: MavlinkConfig = toml::from_str(&format!(
        "url = \"udpin:127.0.0.1:{port}\"\nprefer = [\"LOCAL_POSITION_NED\"]\nidle_timeout = 1\nmax_rate = 0\nmax_speed = 0"
    ))
    .map_err(|e| std::io::Error::other(e.to_string()))?;
    let c = cx(
        std::path::Path::new("."),
        "mavlink",
        &[],
        Some(&Topic::Position),
        UpstreamDt::None,
    );
    let source = cfg.build(&c)?;
    let n = (target_hz * seconds).round() as u64;
    // Pre-encoded, so the sender's cost is the syscall only.
    let frames: Vec<Vec<u8>> = (0..n)
        .map(|i| {
            let a = (i % u64::from(aircraft)) as u32;
            let k = i / u64::from(aircraft);
            let msg: MavMessage = position_message(
                PositionMessage::LocalNed,
                1.0 + k as f64 * 0.001,
                [k as f64 * 0.01, a as f64, 10.0],
            );
            encode(
                MavlinkVersion::V2,
                MavHeader {
                    system_id: 1 + a,
                    component_id: 1,
                    sequence: k as u8,
                },
                &msg,
            )
        })
        .collect();
    // The source on the in-memory bus, its output collected here.
    let hub = Hub::new();
    let bus = hub.bus("bench");
    let (out_tx, out_rx) = flume::unbounded();
    let _collector = bus.subscribe(&Topic::Position, "collector", 0, out_tx)?;
    let publisher = bus.publisher(&Topic::Position)?;
    let (_no_input, queue) = flume::bounded(1);
    let (stop_tx, stop_rx) = flume::bounded::<()>(1);
    let mut io = Io::new(
        "mavlink",
        "bench",
        queue,
        stop_rx,
        Vec::new(),
        Some(publisher),
    );
    let probe = encode(
        MavlinkVersion::V2,
        MavHeader {
            system_id: 250,
            component_id: 1,
            sequence: 0,
        },
        &position_message(PositionMessage::LocalNed, 0.5, [0.0; 3]),
    );
    let cpu0 = cpu_time::ProcessTime::now();
    let (counters, sender_cpu, send_secs) = std::thread::scope(|s| {
        let runner = s.spawn(move || {
            let r = Box::new(source).run(&mut io);
            let _ = io.finish();
            (r, io.counters())
        });
        let sock = UdpSocket::bind("127.0.0.1:0")?;
        let to = ("127.0.0.1", port);
        // The source binds once it runs: a probe aircraft (system 250) until one is published.
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            sock.send_to(&probe, to)?;
            if out_rx.recv_timeout(Duration::from_millis(20)).is_ok() {
                break;
            }
            if Instant::now() > deadline {
                drop(stop_tx);
                return Err(BenchError::Io(std::io::Error::other(
                    "the mavlink source never received the probe",
                )));
            }
        }
        let t0 = cpu_time::ThreadTime::now();
        let start = Instant::now();
        for (i, f) in frames.iter().enumerate() {
            if i % 64 == 0 {
                let due = start + Duration::from_secs_f64(i as f64 / target_hz);
                if let Some(w) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(w);
                }
            }
            sock.send_to(f, to)?;
        }
        let (sender_cpu, send_secs) = (t0.elapsed(), start.elapsed().as_secs_f64());
        let (result, counters) = runner
            .join()
            .map_err(|_| std::io::Error::other("the source panicked"))?;
        result.map_err(|e| std::io::Error::other(e.to_string()))?;
        drop(stop_tx);
        Ok::<_, BenchError>((counters, sender_cpu, send_secs))
    })?;
    let process = cpu0.elapsed();
    // The probe's fixes all have one time: the first is published, the rest are counted as
    // `duplicate_time` (the run's own fixes have distinct times), and neither is the run's.
    let published = counters.sent.saturating_sub(1);
    let dropped: u64 = counters
        .dropped
        .iter()
        .filter(|(r, _)| r.as_str() != "duplicate_time")
        .map(|(_, n)| n)
        .sum();
    let source_cpu = process.saturating_sub(sender_cpu).as_secs_f64();
    Ok(MavlinkBenchRow {
        target_hz,
        sent: n,
        send_hz: n as f64 / send_secs.max(1e-9),
        published,
        dropped,
        lost: n.saturating_sub(published + dropped),
        cpu_core_fraction: source_cpu / send_secs.max(1e-9),
        cpu_us_per_position: source_cpu * 1e6 / published.max(1) as f64,
    })
}
