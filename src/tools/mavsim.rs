//! `touchdown mavsim`: recorded flights played as live MAVLink aircraft, so the `mavlink` source
//! can be run end to end with no hardware. Each flight is one aircraft (system id: `first_sysid`
//! plus its index; component 1), all starting together and paced by their own times (times
//! `speed`; 0 = as fast as the socket takes them). Each sends a HEARTBEAT and
//! `EXTENDED_SYS_STATE` IN_AIR first, then every sample as one `LOCAL_POSITION_NED` (site ENU
//! to NED) or `GLOBAL_POSITION_INT` (site ENU to WGS-84 around `origin`) datagram, then
//! ON_GROUND (its touchdown). What is sent can also be written as a `.tlog`.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::time::{Duration, Instant};

use mavlink::dialects::common::{
    EXTENDED_SYS_STATE_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
    MavAutopilot, MavLandedState, MavMessage, MavModeFlag, MavState, MavType, MavVtolState,
};
use mavlink::{MavHeader, MavlinkVersion};
use thiserror::Error;

use crate::core::geodesy::Origin;
use crate::core::msg::Point;
use crate::formats::flight_log::LoggedFlight;
use crate::formats::mavlink_wire::{encode, write_tlog_record};

/// Which position message the aircraft send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PositionMessage {
    LocalNed,
    GlobalInt(Origin),
}

#[derive(Debug, Clone)]
pub struct MavsimConfig {
    pub to: SocketAddr,
    pub version: MavlinkVersion,
    pub message: PositionMessage,
    pub speed: f64,
    pub first_sysid: u32,
}

#[derive(Debug, Error)]
pub enum MavsimError {
    #[error("UDP to {to}: {why}")]
    Socket { to: SocketAddr, why: String },
    #[error("{path}: {why}")]
    Tlog {
        path: std::path::PathBuf,
        why: String,
    },
    #[error("system id {0} is over 255, the most MAVLink 1 (and a u8 header) allows")]
    SysId(u32),
}

/// What was sent.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Sent {
    pub positions: u64,
    pub frames: u64,
    pub seconds: f64,
}

fn state(landed: MavLandedState) -> MavMessage {
    MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
        vtol_state: MavVtolState::MAV_VTOL_STATE_MC,
        landed_state: landed,
    })
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// The position message of one sample at `t` seconds (its vehicle time).
pub fn position_message(msg: PositionMessage, t: f64, p: Point) -> MavMessage {
    let time_boot_ms = (t * 1000.0).round().clamp(0.0, u32::MAX as f64) as u32;
    match msg {
        PositionMessage::LocalNed => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms,
            x: p[1] as f32,
            y: p[0] as f32,
            z: -p[2] as f32,
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
        }),
        PositionMessage::GlobalInt(origin) => {
            let (lat, lon, alt) = origin.geodetic(p);
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms,
                lat: (lat * 1e7).round() as i32,
                lon: (lon * 1e7).round() as i32,
                alt: (alt * 1e3).round() as i32,
                relative_alt: (p[2] * 1e3).round() as i32,
                vx: 0,
                vy: 0,
                vz: 0,
                hdg: u16::MAX,
            })
        }
    }
}

/// Plays `flights` to `cfg.to`; with `tlog`, also writes every frame sent there.
pub fn run(
    cfg: &MavsimConfig,
    flights: &[LoggedFlight],
    tlog: Option<&Path>,
) -> Result<Sent, MavsimError> {
    let last = cfg.first_sysid + flights.len().saturating_sub(1) as u32;
    if last > 255 {
        return Err(MavsimError::SysId(last));
    }
    let sock_err = |e: std::io::Error| MavsimError::Socket {
        to: cfg.to,
        why: e.to_string(),
    };
    let bind: SocketAddr = if cfg.to.is_ipv4() {
        SocketAddr::from(([0, 0, 0, 0], 0))
    } else {
        SocketAddr::from(([0u16; 8], 0))
    };
    let sock = UdpSocket::bind(bind).map_err(sock_err)?;
    let mut log = Vec::new();
    let mut sent = Sent::default();
    let mut seqs = vec![0u8; flights.len()];
    let mut send = |f: usize, msg: &MavMessage, sent: &mut Sent| -> Result<(), MavsimError> {
        let header = MavHeader {
            system_id: cfg.first_sysid + f as u32,
            component_id: 1,
            sequence: seqs[f],
        };
        seqs[f] = seqs[f].wrapping_add(1);
        let bytes = encode(cfg.version, header, msg);
        sock.send_to(&bytes, cfg.to).map_err(sock_err)?;
        if tlog.is_some() {
            let now_us = crate::core::msg::now_ns() / 1000;
            write_tlog_record(&mut log, now_us.max(0) as u64, &bytes);
        }
        sent.frames += 1;
        Ok(())
    };
    let start = Instant::now();
    for f in 0..flights.len() {
        send(f, &heartbeat(), &mut sent)?;
        send(
            f,
            &state(MavLandedState::MAV_LANDED_STATE_IN_AIR),
            &mut sent,
        )?;
    }
    // Merge flights by time since their own first sample, as `replay` does.
    let t0: Vec<f64> = flights
        .iter()
        .map(|f| f.samples.first().map(|s| s.0).unwrap_or(0.0))
        .collect();
    let mut heap: BinaryHeap<Reverse<(i64, usize, usize)>> = flights
        .iter()
        .enumerate()
        .filter(|(_, fl)| !fl.samples.is_empty())
        .map(|(f, _)| Reverse((0, f, 0)))
        .collect();
    while let Some(Reverse((rel_us, f, i))) = heap.pop() {
        if cfg.speed > 0.0 {
            let due = start + Duration::from_secs_f64(rel_us.max(0) as f64 / 1e6 / cfg.speed);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        let (t, p) = flights[f].samples[i];
        send(f, &position_message(cfg.message, t, p), &mut sent)?;
        sent.positions += 1;
        if let Some(&(tn, _)) = flights[f].samples.get(i + 1) {
            let rel = ((tn - t0[f]) * 1e6).round() as i64;
            heap.push(Reverse((rel.max(rel_us), f, i + 1)));
        } else {
            send(
                f,
                &state(MavLandedState::MAV_LANDED_STATE_ON_GROUND),
                &mut sent,
            )?;
        }
    }
    sent.seconds = start.elapsed().as_secs_f64();
    if let Some(path) = tlog {
        std::fs::write(path, &log).map_err(|e| MavsimError::Tlog {
            path: path.to_path_buf(),
            why: e.to_string(),
        })?;
    }
    Ok(sent)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formats::mavlink_wire::{parse_datagram, read_tlog};

    /// Over a real loopback socket: every frame arrives, in the documented order, and the tlog
    /// holds the same frames.
    #[test]
    fn sends_each_flight_as_one_aircraft_and_logs_it() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let flights = vec![
            LoggedFlight {
                id: "a".into(),
                samples: vec![(0.0, [1.0, 2.0, 3.0]), (0.1, [1.5, 2.0, 3.0])],
            },
            LoggedFlight {
                id: "b".into(),
                samples: vec![(5.0, [0.0, 0.0, 1.0])],
            },
        ];
        let cfg = MavsimConfig {
            to: rx.local_addr().unwrap(),
            version: MavlinkVersion::V1,
            message: PositionMessage::LocalNed,
            speed: 0.0,
            first_sysid: 10,
        };
        let dir = tempfile::tempdir().unwrap();
        let tlog = dir.path().join("out.tlog");
        let sent = run(&cfg, &flights, Some(&tlog)).unwrap();
        assert_eq!((sent.positions, sent.frames), (3, 9));
        let mut got = Vec::new();
        let mut buf = [0u8; 512];
        for _ in 0..sent.frames {
            let n = rx.recv(&mut buf).unwrap();
            for f in parse_datagram(&buf[..n]) {
                let f = f.unwrap();
                got.push((f.system_id, mavlink::Message::message_name(&f.msg)));
            }
        }
        assert_eq!(got.len(), 9);
        assert_eq!(got[4], (10, "LOCAL_POSITION_NED"));
        assert_eq!(
            got.iter().filter(|g| g.1 == "EXTENDED_SYS_STATE").count(),
            4
        );
        let logged = read_tlog(&std::fs::read(&tlog).unwrap());
        assert_eq!(logged.len(), 9);
        assert!(logged.iter().all(|r| r.frame.is_ok() && r.time_us > 0));
    }
}
