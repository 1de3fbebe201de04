//! Source `natnet`: OptiTrack Motive's NatNet rigid-body frames over UDP (unicast, or a
//! multicast group joined on a given interface), decoded by the `natnet` crate (NatNet 3.x and
//! 4.x; the server's protocol version is configured, as a frame does not carry it).
//!
//! Each tracked rigid body of a frame is one fix: `bodies` maps its id to a vehicle id (an
//! unlisted body is `body<ID>` with `unmapped = "generate"`, or dropped as `unknown_vehicle`);
//! a body Motive reports as not tracked is dropped as `not_tracked`. The mocap frame becomes the
//! site frame by `up` (Motive's default `"y"`: east = x, north = −z, up = y; `"z"`: as is) and
//! `offset` (the mocap origin in the site frame, metres). Vehicle time is the frame's software
//! timestamp (seconds since Motive started). A datagram the crate cannot decode is counted as
//! `malformed_frame`; other NatNet messages (model definitions, server info) are ignored.
//! Rate cap, jumps and time going back: [`super::admission`].

use std::collections::BTreeMap;
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use serde::Deserialize;
use tracing::info;

use super::admission::{Admission, AdmissionConfig};
use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io};
use crate::core::msg::{Point, Position, now_ns, validate_id};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum Up {
    #[serde(rename = "y")]
    Y,
    #[serde(rename = "z")]
    Z,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UnmappedBody {
    Generate,
    Drop,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NatnetConfig {
    /// Address and port to receive frames on (Motive's data port is 1511).
    #[serde(default = "default_listen")]
    pub listen: SocketAddr,
    /// Multicast group to join (Motive's default 239.255.42.99); unset or `""`: unicast.
    #[serde(default, deserialize_with = "group_or_none")]
    pub multicast: Option<Ipv4Addr>,
    /// Interface address to join the group on.
    #[serde(default = "default_interface")]
    pub interface: Ipv4Addr,
    /// The server's NatNet protocol version, `"MAJOR.MINOR"` (3.0, 3.1, 4.0, 4.1).
    #[serde(default = "default_version")]
    pub version: String,
    #[serde(default = "default_up")]
    pub up: Up,
    /// The mocap origin's position in the site frame (east, north, up), metres.
    #[serde(default)]
    pub offset: [f64; 3],
    /// Rigid body id → vehicle id.
    #[serde(default)]
    pub bodies: BTreeMap<String, String>,
    #[serde(default = "default_unmapped")]
    pub unmapped: UnmappedBody,
    /// End after this many seconds without a datagram, once one has come (0: run until stopped).
    #[serde(default)]
    pub idle_timeout: f64,
    #[serde(default = "super::replay::default_frame")]
    pub frame: String,
    #[serde(flatten)]
    pub admission: AdmissionConfig,
}

/// `""` is no group (so `--set natnet.multicast=""` turns a multicast pipeline to unicast).
fn group_or_none<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<Ipv4Addr>, D::Error> {
    let s = String::deserialize(d)?;
    if s.is_empty() {
        return Ok(None);
    }
    s.parse().map(Some).map_err(serde::de::Error::custom)
}

fn default_listen() -> SocketAddr {
    SocketAddr::from(([0, 0, 0, 0], 1511))
}
fn default_interface() -> Ipv4Addr {
    Ipv4Addr::UNSPECIFIED
}
fn default_version() -> String {
    "4.1".into()
}
fn default_up() -> Up {
    Up::Y
}
fn default_unmapped() -> UnmappedBody {
    UnmappedBody::Generate
}

fn parse_version(v: &str) -> Result<natnet::Version, String> {
    let bad = || format!("version {v:?}: expected MAJOR.MINOR, e.g. \"4.1\"");
    let (a, b) = v.split_once('.').ok_or_else(bad)?;
    let version = natnet::Version::new(
        a.parse().map_err(|_| bad())?,
        b.parse().map_err(|_| bad())?,
        0,
        0,
    );
    natnet::Decoder::new(version).map_err(|e| format!("version {v:?}: {e}"))?;
    Ok(version)
}

impl Spec for NatnetConfig {
    fn problems(&self) -> Vec<String> {
        let mut out = self.admission.problems();
        if let Err(e) = parse_version(&self.version) {
            out.push(e);
        }
        if let Some(g) = self.multicast
            && !g.is_multicast()
        {
            out.push(format!("multicast = {g} is not a multicast address"));
        }
        if !(self.idle_timeout >= 0.0 && self.idle_timeout.is_finite()) {
            out.push(format!("idle_timeout = {} must be >= 0", self.idle_timeout));
        }
        for (k, v) in &self.bodies {
            if k.parse::<i32>().is_err() {
                out.push(format!("bodies: {k:?} is not a rigid body id"));
            }
            if let Err(e) = validate_id("vehicle", v) {
                out.push(format!("bodies.{k}: {e}"));
            }
        }
        out
    }

    fn emits(&self, t: &Topic) -> bool {
        *t == Topic::Position
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for NatnetConfig {
    const TYPE: &'static str = "natnet";
    const ROLE: Role = Role::Source;
}

impl NatnetConfig {
    pub fn build(&self, _cx: &BuildCx) -> Result<NatnetSource, BuildError> {
        let invalid = |key: &'static str| move |why: String| BuildError::Config { key, why };
        let version = parse_version(&self.version).map_err(invalid("version"))?;
        let decoder =
            natnet::Decoder::new(version).map_err(|e| invalid("version")(e.to_string()))?;
        let mut bodies = BTreeMap::new();
        for (k, v) in &self.bodies {
            let id: i32 = k
                .parse()
                .map_err(|_| invalid("bodies")(format!("{k:?} is not a rigid body id")))?;
            bodies.insert(id, v.clone());
        }
        Ok(NatnetSource {
            cfg: self.clone(),
            decoder,
            bodies,
            socket: None,
        })
    }
}

pub struct NatnetSource {
    cfg: NatnetConfig,
    decoder: natnet::Decoder,
    bodies: BTreeMap<i32, String>,
    /// A socket bound before the run (tests queue datagrams on it first); `None`: `run` binds
    /// `listen`, so that building (`touchdown check`) opens no port.
    socket: Option<UdpSocket>,
}

impl NatnetSource {
    fn site_point(&self, p: [f32; 3]) -> Point {
        let [x, y, z] = p.map(f64::from);
        let o = self.cfg.offset;
        match self.cfg.up {
            Up::Y => [x + o[0], -z + o[1], y + o[2]],
            Up::Z => [x + o[0], y + o[1], z + o[2]],
        }
    }

    fn vehicle_of(&self, id: i32) -> Option<String> {
        match (self.bodies.get(&id), self.cfg.unmapped) {
            (Some(v), _) => Some(v.clone()),
            (None, UnmappedBody::Generate) => Some(format!("body{id}")),
            (None, UnmappedBody::Drop) => None,
        }
    }

    /// Publishes every usable body of one datagram.
    fn datagram(
        &self,
        io: &mut Io,
        adm: &mut Admission,
        bytes: &[u8],
        from: SocketAddr,
    ) -> Result<(), ComponentError> {
        let frame = match self.decoder.parse(bytes) {
            Ok(m) => match m.into_message() {
                natnet::Message::FrameOfData(f) => f,
                _ => return Ok(()),
            },
            Err(e) => {
                io.drop_msg(
                    "malformed_frame",
                    format!("{} bytes from {from}: {e}", bytes.len()),
                );
                return Ok(());
            }
        };
        let now = Instant::now();
        let recv_ns = now_ns();
        let ts = frame.timing.timestamp;
        // Seconds since Motive started: anything outside ±292 years is not a time.
        if !(ts.is_finite() && ts.abs() < 9.2e9) {
            io.drop_msg(
                "bad_time",
                format!("frame {} timestamp {ts}", frame.frame_number),
            );
            return Ok(());
        }
        let t_ns = (ts * 1e9).round() as i64;
        for body in &frame.rigid_bodies {
            let Some(vehicle) = self.vehicle_of(body.id) else {
                io.drop_msg(
                    "unknown_vehicle",
                    format!("rigid body {} not in bodies", body.id),
                );
                continue;
            };
            if !body.tracking_valid() {
                io.drop_vehicle(
                    &vehicle,
                    "not_tracked",
                    format!("rigid body {} in frame {}", body.id, frame.frame_number),
                );
                continue;
            }
            let point = self.site_point(body.position);
            match adm.admit(&vehicle, t_ns, point, now) {
                Ok(a) => {
                    let p = Position {
                        site: io.site().to_string(),
                        vehicle: vehicle.clone(),
                        source: io.id().to_string(),
                        frame: self.cfg.frame.clone(),
                        t_ns,
                        recv_ns,
                        seq: a.seq,
                        track: a.track,
                        end_of_track: false,
                        x: point[0],
                        y: point[1],
                        z: point[2],
                    };
                    io.publish(&vehicle, &p)?;
                }
                // Not counted per vehicle: ids from the network must not grow any table.
                Err(r) if r.reason == "vehicle_limit" => io.drop_msg(r.reason, r.detail),
                Err(r) => io.drop_vehicle(&vehicle, r.reason, r.detail),
            }
        }
        Ok(())
    }
}

impl Component for NatnetSource {
    fn run(mut self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        let listen = self.cfg.listen;
        let net = |what: &'static str, addr: String| {
            move |source: std::io::Error| ComponentError::Net { what, addr, source }
        };
        let sock = match self.socket.take() {
            Some(s) => s,
            None => UdpSocket::bind(listen).map_err(net("bind udp", listen.to_string()))?,
        };
        if let Some(group) = self.cfg.multicast {
            sock.join_multicast_v4(&group, &self.cfg.interface)
                .map_err(net(
                    "join multicast group",
                    format!("{group} on {}", self.cfg.interface),
                ))?;
        }
        sock.set_read_timeout(Some(Duration::from_millis(100)))
            .map_err(net("set a read timeout on", listen.to_string()))?;
        info!(listen = %self.cfg.listen, multicast = ?self.cfg.multicast, "listening for NatNet");
        let idle =
            (self.cfg.idle_timeout > 0.0).then(|| Duration::from_secs_f64(self.cfg.idle_timeout));
        let mut adm = Admission::new(self.cfg.admission.clone());
        let mut buf = vec![0u8; 65536];
        let mut last: Option<Instant> = None;
        while !io.stop_requested() {
            match sock.recv_from(&mut buf) {
                Ok((n, from)) => {
                    last = Some(Instant::now());
                    self.datagram(io, &mut adm, &buf[..n], from)?;
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => tracing::warn!("NatNet receive: {e}"),
            }
            if let (Some(idle), Some(t)) = (idle, last)
                && t.elapsed() >= idle
            {
                info!("no NatNet frame for {idle:?}: ending");
                break;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_problems_are_named() {
        let cfg: NatnetConfig = toml::from_str(
            "version = \"2.9\"\nmulticast = \"10.0.0.1\"\n[bodies]\n\"one\" = \"a\"\n\"2\" = \"b/c\"",
        )
        .unwrap();
        let p = cfg.problems().join("\n");
        for want in ["2.9", "10.0.0.1", "\"one\"", "b/c"] {
            assert!(p.contains(want), "{want} not in {p}");
        }
        let ok: NatnetConfig = toml::from_str("version = \"3.1\"").unwrap();
        assert!(ok.problems().is_empty(), "{:?}", ok.problems());
    }

    #[test]
    fn y_up_mocap_is_turned_into_east_north_up() {
        let cfg: NatnetConfig = toml::from_str("offset = [10.0, 20.0, 0.0]").unwrap();
        let cx_dir = std::path::Path::new(".");
        let cx = crate::component::harness::cx(
            cx_dir,
            "natnet",
            &[],
            Some(&crate::bus::Topic::Position),
            crate::component::UpstreamDt::None,
        );
        let src = cfg.build(&cx).unwrap();
        // Motive y-up: x right, y up, z towards the viewer (south).
        assert_eq!(src.site_point([1.0, 2.0, 3.0]), [11.0, 17.0, 2.0]);
    }

    /// Five NatNet 4.1 frames as `tests/peers/natnet_sender.py --self-check` sent them (each
    /// decoded by OptiTrack's natnetsdk before sending), captured from loopback: u32 length,
    /// datagram. Rigid body 1 starts at (1, 2, 3) and moves +x at 1 m/s, body 9 is unmapped;
    /// frame n is at n / 100 s.
    fn captured_frames() -> Vec<Vec<u8>> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/natnet-4.1-frames.bin");
        let bytes = std::fs::read(&path).unwrap();
        let mut frames = Vec::new();
        let mut rest = &bytes[..];
        while !rest.is_empty() {
            let (len, tail) = rest.split_at(4);
            let n = u32::from_le_bytes(len.try_into().unwrap()) as usize;
            frames.push(tail[..n].to_vec());
            rest = &tail[n..];
        }
        frames
    }

    #[test]
    fn frames_from_a_real_encoder_become_positions_over_the_memory_bus() {
        let cfg: NatnetConfig = toml::from_str(
            "version = \"4.1\"\nunmapped = \"drop\"\nidle_timeout = 0.3\n[bodies]\n\"1\" = \"uas1\"",
        )
        .unwrap();
        let dir = std::path::Path::new(".");
        let out = crate::bus::Topic::Position;
        let cx = crate::component::harness::cx(
            dir,
            "natnet",
            &[],
            Some(&out),
            crate::component::UpstreamDt::None,
        );
        let mut src = cfg.build(&cx).unwrap();
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        let to = sock.local_addr().unwrap();
        let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
        let frames = captured_frames();
        assert_eq!(frames.len(), 5);
        // Queued in the bound socket before the source runs: nothing can be missed.
        for f in &frames {
            sender.send_to(f, to).unwrap();
        }
        // A frame cut short: decoded, refused, counted.
        sender.send_to(&frames[0][..40], to).unwrap();
        src.socket = Some(sock);
        let driven =
            crate::component::harness::drive(Box::new(src), "t", &[], Some(&out), 16).unwrap();
        driven.assert_ran();
        let got: Vec<Position> = driven.messages();
        assert_eq!(got.len(), 5, "{got:?}");
        for (n, p) in got.iter().enumerate() {
            assert_eq!((p.vehicle.as_str(), p.seq), ("uas1", n as u64));
            assert_eq!(p.t_ns, n as i64 * 10_000_000);
            // y-up Motive (the default) to east-north-up: (x, -z, y).
            let x = f64::from(1.0f32 + 0.01 * n as f32);
            assert!((p.x - x).abs() < 1e-6, "{p:?}");
            assert_eq!((p.y, p.z), (-3.0, 2.0), "{p:?}");
        }
        let dropped = &driven.counters.dropped;
        assert_eq!(dropped.get("unknown_vehicle"), Some(&5), "{dropped:?}");
        assert_eq!(dropped.get("malformed_frame"), Some(&1), "{dropped:?}");
    }
}
