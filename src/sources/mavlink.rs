//! Source `mavlink`: live MAVLink telemetry (UDP in, UDP out, TCP out) or a recorded `.tlog`,
//! many aircraft on one link, MAVLink 1 and 2, as positions in the site frame.
//!
//! - **Vehicles** are (system id, component id) pairs, named by `vehicles` (`"42"` or
//!   `"42:1"` → id); an unmapped one gets `sys42` (`sys42c191` for a component other than 1)
//!   with `unmapped = "generate"`, or is dropped as `unknown_vehicle` with `"drop"`.
//! - **Positions** from `LOCAL_POSITION_NED` (NED → site ENU, plus `local_offset`: where the
//!   vehicle's local origin is in the site frame), `GLOBAL_POSITION_INT` (WGS-84 → ENU around
//!   `origin`, by [`crate::core::geodesy`]), `ODOMETRY` (frames LOCAL_NED and LOCAL_ENU) and
//!   `ATT_POS_MOCAP` (NED). When an aircraft sends several, the first kind in `prefer` that
//!   it has sent in the last `prefer_for` seconds wins; the others are counted as `superseded`.
//!   Switching kind starts a new track (their clocks and origins differ).
//! - **Touchdown**: `EXTENDED_SYS_STATE.landed_state = ON_GROUND` publishes the last fix again
//!   marked `end_of_track`, and the vehicle's fixes are dropped (`on_ground`) until it reports
//!   IN_AIR, TAKEOFF or LANDING, which starts a new track.
//! - **Time**: `t_ns` is the vehicle's (`time_boot_ms`, `time_usec`), `recv_ns` the host's (a
//!   tlog's own record time). Reboots, jumps and floods: [`super::admission`].
//! - **Bad bytes** are parsed by [`crate::formats::mavlink_wire`] and each counted by reason.
//!
//! With `tlog`, the file is played at its recorded pace times `speed` (0: as fast as the
//! pipeline takes it) and the source ends at its end; live, it runs until stopped, or until
//! nothing has arrived for `idle_timeout` seconds after the first frame.

use std::collections::BTreeMap;
use std::io::Read;
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use mavlink::Message as _;
use mavlink::dialects::common::{MavFrame, MavLandedState, MavMessage};
use serde::Deserialize;
use tracing::{info, warn};

use super::admission::{Admission, AdmissionConfig};
use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io};
use crate::core::geodesy::Origin;
use crate::core::msg::{Point, Position, now_ns, validate_id};
use crate::formats::mavlink_wire::{Frame, Refusal, StreamParser, parse_datagram, read_tlog};

/// The position messages, by the names `prefer` uses.
pub const POSITION_MESSAGES: &[&str] = &[
    "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED",
    "ODOMETRY",
    "ATT_POS_MOCAP",
];

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Unmapped {
    Generate,
    Drop,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MavlinkConfig {
    /// `udpin:IP:PORT` (listen), `udpout:IP:PORT` or `tcpout:IP:PORT` (connect out).
    #[serde(default = "default_url")]
    pub url: String,
    /// Play this `.tlog` instead of listening (relative to the pipeline file).
    #[serde(default)]
    pub tlog: Option<PathBuf>,
    /// Real-time factor of a tlog; 0 plays as fast as the pipeline accepts.
    #[serde(default = "default_speed")]
    pub speed: f64,
    /// Site origin for GLOBAL_POSITION_INT.
    #[serde(default)]
    pub origin: Option<Origin>,
    /// Where the vehicles' local NED origin is in the site frame (east, north, up), metres.
    #[serde(default)]
    pub local_offset: [f64; 3],
    /// Position messages in order of preference; others are not used.
    #[serde(default = "default_prefer")]
    pub prefer: Vec<String>,
    /// Seconds a preferred kind stays preferred after its last message.
    #[serde(default = "default_prefer_for")]
    pub prefer_for: f64,
    /// `"SYS"` or `"SYS:COMP"` → vehicle id.
    #[serde(default)]
    pub vehicles: BTreeMap<String, String>,
    #[serde(default = "default_unmapped")]
    pub unmapped: Unmapped,
    /// End after this many seconds without a frame, once one has come (0: run until stopped).
    #[serde(default)]
    pub idle_timeout: f64,
    #[serde(default = "super::replay::default_frame")]
    pub frame: String,
    #[serde(flatten)]
    pub admission: AdmissionConfig,
}

fn default_url() -> String {
    "udpin:0.0.0.0:14550".into()
}
fn default_speed() -> f64 {
    1.0
}
fn default_prefer() -> Vec<String> {
    POSITION_MESSAGES.iter().map(|s| s.to_string()).collect()
}
fn default_prefer_for() -> f64 {
    2.0
}
fn default_unmapped() -> Unmapped {
    Unmapped::Generate
}

/// Where the bytes come from.
#[derive(Debug, Clone, PartialEq)]
pub enum Link {
    UdpIn(SocketAddr),
    UdpOut(SocketAddr),
    TcpOut(SocketAddr),
}

impl Link {
    pub fn parse(url: &str) -> Result<Self, String> {
        let (scheme, addr) = url
            .split_once(':')
            .ok_or_else(|| format!("url {url:?}: expected udpin:|udpout:|tcpout:IP:PORT"))?;
        let addr: SocketAddr = addr
            .parse()
            .map_err(|e| format!("url {url:?}: address {addr:?}: {e}"))?;
        match scheme {
            "udpin" => Ok(Link::UdpIn(addr)),
            "udpout" => Ok(Link::UdpOut(addr)),
            "tcpout" => Ok(Link::TcpOut(addr)),
            other => Err(format!(
                "url {url:?}: transport {other:?} (known: udpin, udpout, tcpout)"
            )),
        }
    }
}

impl Spec for MavlinkConfig {
    fn problems(&self) -> Vec<String> {
        let mut out = self.admission.problems();
        if self.tlog.is_none()
            && let Err(e) = Link::parse(&self.url)
        {
            out.push(e);
        }
        if !(self.speed >= 0.0 && self.speed.is_finite()) {
            out.push(format!("speed = {} must be >= 0", self.speed));
        }
        if !(self.idle_timeout >= 0.0 && self.idle_timeout.is_finite()) {
            out.push(format!("idle_timeout = {} must be >= 0", self.idle_timeout));
        }
        if !(self.prefer_for >= 0.0 && self.prefer_for.is_finite()) {
            out.push(format!("prefer_for = {} must be >= 0", self.prefer_for));
        }
        if self.prefer.is_empty() {
            out.push("prefer must name at least one position message".into());
        }
        for m in &self.prefer {
            if !POSITION_MESSAGES.contains(&m.as_str()) {
                out.push(format!("prefer: {m:?} is not one of {POSITION_MESSAGES:?}"));
            }
        }
        match &self.origin {
            Some(o) => out.extend(o.problems()),
            None if self.prefer.iter().any(|m| m == "GLOBAL_POSITION_INT") => out.push(
                "GLOBAL_POSITION_INT needs origin = { lat, lon, alt } (or leave it out of prefer)"
                    .into(),
            ),
            None => {}
        }
        for (k, v) in &self.vehicles {
            if let Err(e) = parse_identity(k) {
                out.push(format!("vehicles: {e}"));
            }
            if let Err(e) = validate_id("vehicle", v) {
                out.push(format!("vehicles.{k}: {e}"));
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

impl Declare for MavlinkConfig {
    const TYPE: &'static str = "mavlink";
    const ROLE: Role = Role::Source;
}

impl MavlinkConfig {
    pub fn build(&self, cx: &BuildCx) -> Result<MavlinkSource, BuildError> {
        let tlog = match &self.tlog {
            None => None,
            Some(p) => {
                let path = cx.resolve(p);
                let bytes = std::fs::read(&path).map_err(|e| BuildError::File {
                    path: path.clone(),
                    why: e.to_string(),
                })?;
                info!(path = %path.display(), bytes = bytes.len(), "tlog loaded");
                Some(bytes)
            }
        };
        let link = match tlog {
            Some(_) => None,
            None => {
                Some(Link::parse(&self.url).map_err(|why| BuildError::Config { key: "url", why })?)
            }
        };
        let mut vehicles = BTreeMap::new();
        for (k, v) in &self.vehicles {
            let id = parse_identity(k).map_err(|why| BuildError::Config {
                key: "vehicles",
                why,
            })?;
            vehicles.insert(id, v.clone());
        }
        Ok(MavlinkSource {
            cfg: self.clone(),
            link,
            tlog,
            vehicles,
        })
    }
}

/// `"42"` → (42, None), `"42:1"` → (42, Some(1)).
fn parse_identity(k: &str) -> Result<(u32, Option<u8>), String> {
    let bad = || format!("{k:?}: expected SYSID or SYSID:COMPID");
    match k.split_once(':') {
        None => Ok((k.parse().map_err(|_| bad())?, None)),
        Some((s, c)) => Ok((
            s.parse().map_err(|_| bad())?,
            Some(c.parse().map_err(|_| bad())?),
        )),
    }
}

pub struct MavlinkSource {
    cfg: MavlinkConfig,
    link: Option<Link>,
    tlog: Option<Vec<u8>>,
    vehicles: BTreeMap<(u32, Option<u8>), String>,
}

/// A position message, reduced to what the pipeline needs.
struct Fix {
    kind: &'static str,
    t_ns: i64,
    point: Point,
}

/// Per-aircraft choice among its position messages.
struct Choice {
    kind: &'static str,
    seen: Instant,
}

/// A `time_usec` as ns, refused (`bad_time`) if it does not fit.
fn usec_to_ns(us: u64) -> Result<i64, &'static str> {
    i64::try_from(us)
        .ok()
        .and_then(|u| u.checked_mul(1000))
        .ok_or("bad_time")
}

/// The source's working state, apart from its link.
struct State<'a> {
    cfg: &'a MavlinkConfig,
    vehicles: &'a BTreeMap<(u32, Option<u8>), String>,
    admission: Admission,
    choice: BTreeMap<String, Choice>,
    site: String,
    source: String,
}

impl State<'_> {
    fn vehicle_of(&self, f: &Frame) -> Option<String> {
        let (s, c) = (f.system_id, f.component_id);
        if let Some(v) = self
            .vehicles
            .get(&(s, Some(c)))
            .or_else(|| self.vehicles.get(&(s, None)))
        {
            return Some(v.clone());
        }
        match self.cfg.unmapped {
            Unmapped::Drop => None,
            Unmapped::Generate if c == 1 => Some(format!("sys{s}")),
            Unmapped::Generate => Some(format!("sys{s}c{c}")),
        }
    }

    /// The fix a message carries, if it is a position message in `prefer`.
    fn fix_of(&self, msg: &MavMessage) -> Option<Result<Fix, &'static str>> {
        let ned = |x: f32, y: f32, z: f32| {
            let o = self.cfg.local_offset;
            [
                f64::from(y) + o[0],
                f64::from(x) + o[1],
                -f64::from(z) + o[2],
            ]
        };
        let fix = match msg {
            MavMessage::LOCAL_POSITION_NED(d) => Fix {
                kind: "LOCAL_POSITION_NED",
                t_ns: i64::from(d.time_boot_ms) * 1_000_000,
                point: ned(d.x, d.y, d.z),
            },
            MavMessage::GLOBAL_POSITION_INT(d) => {
                let origin = self.cfg.origin?;
                Fix {
                    kind: "GLOBAL_POSITION_INT",
                    t_ns: i64::from(d.time_boot_ms) * 1_000_000,
                    point: origin.enu(
                        f64::from(d.lat) * 1e-7,
                        f64::from(d.lon) * 1e-7,
                        f64::from(d.alt) * 1e-3,
                    ),
                }
            }
            MavMessage::ODOMETRY(d) => {
                let point = match d.frame_id {
                    MavFrame::MAV_FRAME_LOCAL_NED => ned(d.x, d.y, d.z),
                    MavFrame::MAV_FRAME_LOCAL_ENU => {
                        let o = self.cfg.local_offset;
                        [
                            f64::from(d.x) + o[0],
                            f64::from(d.y) + o[1],
                            f64::from(d.z) + o[2],
                        ]
                    }
                    _ => return Some(Err("unsupported_frame")),
                };
                Fix {
                    kind: "ODOMETRY",
                    t_ns: match usec_to_ns(d.time_usec) {
                        Ok(t) => t,
                        Err(e) => return Some(Err(e)),
                    },
                    point,
                }
            }
            MavMessage::ATT_POS_MOCAP(d) => Fix {
                kind: "ATT_POS_MOCAP",
                t_ns: match usec_to_ns(d.time_usec) {
                    Ok(t) => t,
                    Err(e) => return Some(Err(e)),
                },
                point: ned(d.x, d.y, d.z),
            },
            _ => return None,
        };
        self.cfg
            .prefer
            .iter()
            .any(|p| p == fix.kind)
            .then_some(Ok(fix))
    }

    /// Whether `kind` is the vehicle's preferred message now; `Some(true)` if it has just
    /// become so after another (a new track: different clock and origin).
    fn chosen(&mut self, vehicle: &str, kind: &'static str, now: Instant) -> Option<bool> {
        let rank = |k: &str| self.cfg.prefer.iter().position(|p| p == k);
        let hold = Duration::from_secs_f64(self.cfg.prefer_for);
        match self.choice.get_mut(vehicle) {
            None => {
                self.choice
                    .insert(vehicle.to_string(), Choice { kind, seen: now });
                Some(false)
            }
            Some(c) if c.kind == kind => {
                c.seen = now;
                Some(false)
            }
            Some(c) if rank(kind) < rank(c.kind) || now.duration_since(c.seen) > hold => {
                info!(
                    vehicle,
                    from = c.kind,
                    to = kind,
                    "position message switched"
                );
                *c = Choice { kind, seen: now };
                Some(true)
            }
            Some(_) => None,
        }
    }

    /// Handles one frame: publishes what it carries, counts what it cannot use.
    fn frame(
        &mut self,
        io: &mut Io,
        f: Frame,
        recv_ns: i64,
        now: Instant,
    ) -> Result<(), ComponentError> {
        let Some(vehicle) = self.vehicle_of(&f) else {
            if self.fix_of(&f.msg).is_some() {
                io.drop_msg(
                    "unknown_vehicle",
                    format!(
                        "system {} component {} not in vehicles",
                        f.system_id, f.component_id
                    ),
                );
            }
            return Ok(());
        };
        if let MavMessage::EXTENDED_SYS_STATE(d) = &f.msg {
            match d.landed_state {
                MavLandedState::MAV_LANDED_STATE_ON_GROUND => {
                    if let Some(td) = self.admission.landed(&vehicle) {
                        let mut p =
                            self.position(&vehicle, td.t_ns, td.point, recv_ns, td.admitted);
                        p.end_of_track = true;
                        info!(vehicle, "touchdown: track ended");
                        io.publish(&vehicle, &p)?;
                    }
                }
                MavLandedState::MAV_LANDED_STATE_UNDEFINED => {}
                _ => self.admission.airborne(&vehicle),
            }
            return Ok(());
        }
        let fix = match self.fix_of(&f.msg) {
            None => return Ok(()),
            Some(Err(reason)) => {
                io.drop_vehicle(
                    &vehicle,
                    reason,
                    format!("{} frame of {vehicle}", f.msg.message_name()),
                );
                return Ok(());
            }
            Some(Ok(fix)) => fix,
        };
        if !self.admission.has_room_for(&vehicle) {
            // Not counted per vehicle: ids from the network must not grow any table.
            io.drop_msg("vehicle_limit", format!("{vehicle}: over max_vehicles"));
            return Ok(());
        }
        let Some(switched) = self.chosen(&vehicle, fix.kind, now) else {
            io.drop_vehicle(
                &vehicle,
                "superseded",
                format!("{} of {vehicle}: a preferred message is arriving", fix.kind),
            );
            return Ok(());
        };
        if switched {
            // A different message's clock and origin: start a new track.
            self.admission.restart(&vehicle);
        }
        match self.admission.admit(&vehicle, fix.t_ns, fix.point, now) {
            Ok(a) => {
                let p = self.position(&vehicle, fix.t_ns, fix.point, recv_ns, a);
                io.publish(&vehicle, &p)?;
            }
            Err(r) => io.drop_vehicle(&vehicle, r.reason, r.detail),
        }
        Ok(())
    }

    fn position(
        &self,
        vehicle: &str,
        t_ns: i64,
        p: Point,
        recv_ns: i64,
        a: super::admission::Admitted,
    ) -> Position {
        Position {
            site: self.site.clone(),
            vehicle: vehicle.to_string(),
            source: self.source.clone(),
            frame: self.cfg.frame.clone(),
            t_ns,
            recv_ns,
            seq: a.seq,
            track: a.track,
            end_of_track: false,
            x: p[0],
            y: p[1],
            z: p[2],
        }
    }

    fn refusal(&self, io: &mut Io, r: Refusal, from: &str) {
        io.drop_msg(r.reason(), format!("from {from}"));
    }
}

/// How long a blocking read waits before the stop flag is looked at again.
const POLL: Duration = Duration::from_millis(100);

impl Component for MavlinkSource {
    fn run(self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        let mut st = State {
            cfg: &self.cfg,
            vehicles: &self.vehicles,
            admission: Admission::new(self.cfg.admission.clone()),
            choice: BTreeMap::new(),
            site: io.site().to_string(),
            source: io.id().to_string(),
        };
        if let Some(bytes) = &self.tlog {
            return play_tlog(&mut st, io, bytes, self.cfg.speed);
        }
        let idle =
            (self.cfg.idle_timeout > 0.0).then(|| Duration::from_secs_f64(self.cfg.idle_timeout));
        match &self.link {
            Some(Link::UdpIn(addr)) => {
                let sock = bind_udp(*addr)?;
                info!(%addr, "listening for MAVLink (UDP)");
                udp_loop(&mut st, io, &sock, None, idle)
            }
            Some(Link::UdpOut(addr)) => {
                let sock = bind_udp(SocketAddr::from(([0, 0, 0, 0], 0)))?;
                info!(remote = %addr, "sending heartbeats to, and reading MAVLink from (UDP)");
                udp_loop(&mut st, io, &sock, Some(*addr), idle)
            }
            Some(Link::TcpOut(addr)) => tcp_loop(&mut st, io, *addr, idle),
            None => Ok(()),
        }
    }
}

/// Whether nothing has come for `idle` since the last frame (never before the first).
fn idle_over(idle: Option<Duration>, last_frame: Option<Instant>) -> bool {
    let over = matches!((idle, last_frame), (Some(i), Some(t)) if t.elapsed() >= i);
    if over {
        info!("no MAVLink for {idle:?}: ending");
    }
    over
}

fn net_err(
    what: &'static str,
    addr: impl std::fmt::Display,
) -> impl FnOnce(std::io::Error) -> ComponentError {
    move |source| ComponentError::Net {
        what,
        addr: addr.to_string(),
        source,
    }
}

fn bind_udp(addr: SocketAddr) -> Result<UdpSocket, ComponentError> {
    let sock = UdpSocket::bind(addr).map_err(net_err("bind udp", addr))?;
    sock.set_read_timeout(Some(POLL))
        .map_err(net_err("set a read timeout on", addr))?;
    Ok(sock)
}

/// A GCS heartbeat: what makes an autopilot or router on the far end of `udpout` send to us.
fn heartbeat() -> Vec<u8> {
    use mavlink::dialects::common::{HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType};
    let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    crate::formats::mavlink_wire::encode(
        mavlink::MavlinkVersion::V2,
        mavlink::MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        },
        &msg,
    )
}

fn udp_loop(
    st: &mut State,
    io: &mut Io,
    sock: &UdpSocket,
    remote: Option<SocketAddr>,
    idle: Option<Duration>,
) -> Result<(), ComponentError> {
    let mut buf = vec![0u8; 65536];
    let mut last_frame: Option<Instant> = None;
    let mut last_beat: Option<Instant> = None;
    let beat = heartbeat();
    while !io.stop_requested() {
        if let Some(r) = remote
            && last_beat.is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            if let Err(e) = sock.send_to(&beat, r) {
                warn!(remote = %r, "heartbeat not sent: {e}");
            }
            last_beat = Some(Instant::now());
        }
        match sock.recv_from(&mut buf) {
            Ok((n, from)) => {
                let now = Instant::now();
                let recv_ns = now_ns();
                last_frame = Some(now);
                for r in parse_datagram(&buf[..n]) {
                    match r {
                        Ok(f) => st.frame(io, f, recv_ns, now)?,
                        Err(e) => st.refusal(io, e, &from.to_string()),
                    }
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => warn!("UDP receive: {e}"),
        }
        if idle_over(idle, last_frame) {
            break;
        }
    }
    Ok(())
}

fn tcp_loop(
    st: &mut State,
    io: &mut Io,
    addr: SocketAddr,
    idle: Option<Duration>,
) -> Result<(), ComponentError> {
    let mut buf = vec![0u8; 65536];
    let mut last_frame: Option<Instant> = None;
    while !io.stop_requested() {
        // Also when the peer has gone: idle counts from the last frame, connected or not.
        if idle_over(idle, last_frame) {
            break;
        }
        let mut stream = match TcpStream::connect_timeout(&addr, Duration::from_secs(1)) {
            Ok(s) => s,
            Err(e) => {
                warn!(%addr, "MAVLink TCP connect: {e}; retrying");
                if !io.sleep_until(Instant::now() + Duration::from_secs(1)) {
                    break;
                }
                continue;
            }
        };
        info!(%addr, "connected (MAVLink over TCP)");
        stream
            .set_read_timeout(Some(POLL))
            .map_err(net_err("set a read timeout on", addr))?;
        let mut parser = StreamParser::default();
        let from = addr.to_string();
        while !io.stop_requested() {
            match stream.read(&mut buf) {
                Ok(0) => {
                    if parser.pending() > 0 {
                        st.refusal(io, Refusal::Truncated, &from);
                    }
                    warn!(%addr, "MAVLink TCP stream closed; reconnecting");
                    break;
                }
                Ok(n) => {
                    let now = Instant::now();
                    let recv_ns = now_ns();
                    last_frame = Some(now);
                    for r in parser.push(&buf[..n]) {
                        match r {
                            Ok(f) => st.frame(io, f, recv_ns, now)?,
                            Err(e) => st.refusal(io, e, &from),
                        }
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => {
                    warn!(%addr, "MAVLink TCP read: {e}; reconnecting");
                    break;
                }
            }
            if idle_over(idle, last_frame) {
                return Ok(());
            }
        }
    }
    Ok(())
}

/// The longest pause a tlog replay makes between two records, µs.
const MAX_TLOG_GAP_US: u64 = 5_000_000;

fn play_tlog(st: &mut State, io: &mut Io, bytes: &[u8], speed: f64) -> Result<(), ComponentError> {
    let records = read_tlog(bytes);
    let start = Instant::now();
    // Paced by good records only, each no earlier than the one before and at most
    // MAX_TLOG_GAP after it: a corrupt stamp must not stall the replay (or rewind it), and a
    // long silence in a recording is played as that much.
    let mut clock: Option<(u64, f64)> = None;
    for r in records {
        let f = match r.frame {
            Ok(f) => f,
            Err(e) => {
                st.refusal(io, e, "tlog");
                continue;
            }
        };
        let rel = match clock {
            None => 0.0,
            Some((prev_us, prev_rel)) => {
                let step = r.time_us.saturating_sub(prev_us).min(MAX_TLOG_GAP_US);
                prev_rel + step as f64 / 1e6
            }
        };
        clock = Some((r.time_us.max(clock.map_or(0, |c| c.0)), rel));
        if speed > 0.0 {
            if !io.sleep_until(start + Duration::from_secs_f64(rel / speed)) {
                break;
            }
        } else if io.stop_requested() {
            break;
        }
        let recv_ns = i64::try_from(r.time_us)
            .ok()
            .and_then(|us| us.checked_mul(1000))
            .unwrap_or(i64::MAX);
        st.frame(io, f, recv_ns, Instant::now())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use mavlink::dialects::common::{
        EXTENDED_SYS_STATE_DATA, GLOBAL_POSITION_INT_DATA, LOCAL_POSITION_NED_DATA, MavVtolState,
    };
    use mavlink::{MavHeader, MavlinkVersion};

    use super::*;
    use crate::bus::Topic;
    use crate::component::UpstreamDt;
    use crate::component::harness::{cx, drive};
    use crate::formats::mavlink_wire::{encode, write_tlog_record};

    const ORIGIN: Origin = Origin {
        lat: 47.397742,
        lon: 8.545594,
        alt: 488.0,
    };

    fn lpn(t_ms: u32, x: f32, y: f32, z: f32) -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: t_ms,
            x,
            y,
            z,
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
        })
    }

    fn landed(state: MavLandedState) -> MavMessage {
        MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
            landed_state: state,
        })
    }

    fn frame(v: MavlinkVersion, sys: u32, msg: &MavMessage) -> Vec<u8> {
        encode(
            v,
            MavHeader {
                system_id: sys,
                component_id: 1,
                sequence: 0,
            },
            msg,
        )
    }

    /// Builds and runs one source config over the in-memory bus, to its end.
    fn drive_cfg(cfg: &MavlinkConfig) -> crate::component::harness::Driven {
        let c = cx(
            Path::new("."),
            "mav",
            &[],
            Some(&Topic::Position),
            UpstreamDt::None,
        );
        let src = cfg.build(&c).expect("build");
        let d = drive(Box::new(src), "t", &[], Some(&Topic::Position), 4).unwrap();
        d.assert_ran();
        d
    }

    fn run_tlog(cfg_extra: &str, records: Vec<Vec<u8>>) -> crate::component::harness::Driven {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.tlog");
        let mut file = Vec::new();
        for (i, r) in records.iter().enumerate() {
            write_tlog_record(&mut file, 1_700_000_000_000_000 + i as u64 * 10_000, r);
        }
        std::fs::write(&path, file).unwrap();
        let cfg: MavlinkConfig = toml::from_str(&format!(
            "tlog = {:?}\nspeed = 0\norigin = {{ lat = {}, lon = {}, alt = {} }}\n{cfg_extra}",
            path.display().to_string(),
            ORIGIN.lat,
            ORIGIN.lon,
            ORIGIN.alt
        ))
        .unwrap();
        assert!(cfg.problems().is_empty(), "{:?}", cfg.problems());
        drive_cfg(&cfg)
    }

    /// Two aircraft, MAVLink 1 and 2, local and global positions: each in the site frame, named
    /// by the map or generated, with vehicle and receive time kept.
    #[test]
    fn frames_become_site_positions_per_vehicle() {
        let (lat, lon, alt) = ORIGIN.geodetic([30.0, -20.0, 15.0]);
        let gpi = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 5000,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            alt: (alt * 1e3).round() as i32,
            relative_alt: 0,
            vx: 0,
            vy: 0,
            vz: 0,
            hdg: 0,
        });
        let d = run_tlog(
            "[vehicles]\n\"7\" = \"uas-7\"",
            vec![
                frame(MavlinkVersion::V1, 7, &lpn(1000, 1.0, 2.0, -3.0)),
                frame(MavlinkVersion::V2, 9, &gpi),
            ],
        );
        let ps = d.messages::<Position>();
        assert_eq!(ps.len(), 2, "{:?}", d.counters);
        assert_eq!(ps[0].vehicle, "uas-7");
        // NED (1, 2, -3) is east 2, north 1, up 3.
        assert_eq!((ps[0].x, ps[0].y, ps[0].z), (2.0, 1.0, 3.0));
        assert_eq!(ps[0].t_ns, 1_000_000_000);
        assert_eq!(ps[0].recv_ns, 1_700_000_000_000_000_000);
        assert_eq!(ps[1].vehicle, "sys9");
        for (got, want) in [ps[1].x, ps[1].y, ps[1].z].iter().zip([30.0, -20.0, 15.0]) {
            assert!((got - want).abs() < 0.02, "{got} vs {want}");
        }
    }

    /// Touchdown ends the track with a marker; fixes on the ground are dropped; a takeoff and a
    /// reboot each start a new track; an unmapped vehicle under `drop` is counted.
    #[test]
    fn touchdown_reboot_and_unknown_vehicles() {
        let v2 = MavlinkVersion::V2;
        let d = run_tlog(
            "unmapped = \"drop\"\n[vehicles]\n\"1\" = \"a\"",
            vec![
                frame(v2, 1, &lpn(100_000, 0.0, 0.0, -10.0)),
                frame(v2, 1, &lpn(100_100, 0.0, 0.0, -9.9)),
                frame(v2, 1, &landed(MavLandedState::MAV_LANDED_STATE_ON_GROUND)),
                frame(v2, 1, &lpn(100_200, 0.0, 0.0, 0.0)),
                frame(v2, 1, &landed(MavLandedState::MAV_LANDED_STATE_TAKEOFF)),
                frame(v2, 1, &lpn(100_300, 0.0, 0.0, -1.0)),
                frame(v2, 1, &lpn(200, 0.0, 0.0, -1.1)),
                frame(v2, 2, &lpn(100, 0.0, 0.0, -1.0)),
            ],
        );
        let ps = d.messages::<Position>();
        let got: Vec<(u64, u32, bool)> = ps
            .iter()
            .map(|p| (p.seq, p.track, p.end_of_track))
            .collect();
        assert_eq!(
            got,
            [
                (0, 0, false),
                (1, 0, false),
                (2, 0, true),
                (3, 1, false),
                (4, 2, false)
            ]
        );
        assert_eq!(ps[2].t_ns, ps[1].t_ns, "the marker repeats the last fix");
        assert_eq!(d.counters.dropped.get("on_ground"), Some(&1));
        assert_eq!(d.counters.dropped.get("unknown_vehicle"), Some(&1));
        assert_eq!(d.counters.dropped_by_vehicle["a"]["on_ground"], 1);
    }

    /// The preferred message wins; the other is counted while the preferred one keeps coming.
    #[test]
    fn the_preferred_message_wins() {
        let gpi = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 1000,
            lat: (ORIGIN.lat * 1e7) as i32,
            lon: (ORIGIN.lon * 1e7) as i32,
            alt: (ORIGIN.alt * 1e3) as i32,
            relative_alt: 0,
            vx: 0,
            vy: 0,
            vz: 0,
            hdg: 0,
        });
        let v2 = MavlinkVersion::V2;
        let d = run_tlog(
            "prefer = [\"LOCAL_POSITION_NED\", \"GLOBAL_POSITION_INT\"]",
            vec![
                frame(v2, 1, &lpn(900, 0.0, 0.0, 0.0)),
                frame(v2, 1, &gpi),
                frame(v2, 1, &lpn(1100, 0.0, 0.0, 0.0)),
            ],
        );
        assert_eq!(d.messages::<Position>().len(), 2);
        assert_eq!(d.counters.dropped.get("superseded"), Some(&1));
    }

    fn drive_live(url: &str) -> crate::component::harness::Driven {
        let cfg: MavlinkConfig = toml::from_str(&format!(
            "url = {url:?}\nprefer = [\"LOCAL_POSITION_NED\"]\nidle_timeout = 1\nmax_speed = 0"
        ))
        .unwrap();
        drive_cfg(&cfg)
    }

    /// `tcpout`: the source connects to a TCP server (an autopilot's or a router's) and parses
    /// frames from the byte stream, however it is cut into reads.
    #[test]
    fn tcpout_parses_frames_from_a_byte_stream() {
        let server = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = server.local_addr().unwrap();
        let feeder = std::thread::spawn(move || {
            use std::io::Write;
            let (mut conn, _) = server.accept().unwrap();
            let mut bytes = Vec::new();
            for i in 0..20u32 {
                bytes.extend(frame(
                    MavlinkVersion::V2,
                    3,
                    &lpn(1000 + i * 10, i as f32, 0.0, -1.0),
                ));
            }
            // Cut mid-frame, with a pause, so frames span reads.
            for chunk in bytes.chunks(17) {
                conn.write_all(chunk).unwrap();
                conn.flush().unwrap();
            }
            // Keep the connection open until the source has gone idle and ended.
            let mut sink = [0u8; 1];
            let _ = std::io::Read::read(&mut conn, &mut sink);
        });
        let d = drive_live(&format!("tcpout:{addr}"));
        let xs: Vec<f64> = d.messages::<Position>().iter().map(|p| p.y).collect();
        assert_eq!(xs, (0..20).map(f64::from).collect::<Vec<_>>());
        drop(d);
        feeder.join().unwrap();
    }

    /// `udpout`: the source sends heartbeats to the far end, which answers to the address they
    /// came from.
    #[test]
    fn udpout_heartbeats_and_reads_the_answers() {
        let far = UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = far.local_addr().unwrap();
        far.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        let responder = std::thread::spawn(move || {
            let mut buf = [0u8; 512];
            let (n, source) = far.recv_from(&mut buf).unwrap();
            // Answer first, so a wrong heartbeat fails the test instead of hanging the source.
            for i in 0..5u32 {
                far.send_to(
                    &frame(MavlinkVersion::V1, 4, &lpn(100 + i, 0.0, i as f32, 0.0)),
                    source,
                )
                .unwrap();
            }
            parse_datagram(&buf[..n])
        });
        let d = drive_live(&format!("udpout:{addr}"));
        let beat = responder.join().unwrap();
        assert!(
            matches!(&beat[..], [Ok(f)] if matches!(f.msg, MavMessage::HEARTBEAT(_))),
            "{beat:?}"
        );
        assert_eq!(d.messages::<Position>().len(), 5);
    }

    /// Untrusted times: a `time_usec` beyond i64 ns is `bad_time`, and a record stamped in the
    /// far future neither stalls a paced replay nor breaks the next one.
    #[test]
    fn absurd_times_are_counted_not_obeyed() {
        use mavlink::dialects::common::ATT_POS_MOCAP_DATA;
        let mocap = |t: u64| {
            MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
                time_usec: t,
                q: [1.0, 0.0, 0.0, 0.0],
                x: 0.0,
                y: 0.0,
                z: -1.0,
            })
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.tlog");
        let mut file = Vec::new();
        let v2 = MavlinkVersion::V2;
        write_tlog_record(&mut file, 1_000_000, &frame(v2, 1, &mocap(1_000)));
        write_tlog_record(&mut file, u64::MAX, &frame(v2, 1, &mocap(u64::MAX)));
        write_tlog_record(&mut file, 1_010_000, &frame(v2, 1, &mocap(2_000)));
        std::fs::write(&path, file).unwrap();
        let cfg: MavlinkConfig = toml::from_str(&format!(
            "tlog = {:?}\nspeed = 10\nprefer = [\"ATT_POS_MOCAP\"]",
            path.display().to_string()
        ))
        .unwrap();
        let d = drive_cfg(&cfg);
        assert_eq!(d.messages::<Position>().len(), 2);
        assert_eq!(d.counters.dropped.get("bad_time"), Some(&1));
    }

    #[test]
    fn config_problems_are_named() {
        let cfg: MavlinkConfig = toml::from_str(
            "url = \"serial:/dev/ttyUSB0\"\nprefer = [\"GPS_RAW_INT\"]\nmax_rate = -1\n[vehicles]\n\"x\" = \"a/b\"",
        )
        .unwrap();
        let p = cfg.problems().join("\n");
        for want in ["serial", "GPS_RAW_INT", "max_rate", "\"x\"", "a/b"] {
            assert!(p.contains(want), "{want} not in {p}");
        }
        let no_origin: MavlinkConfig = toml::from_str("").unwrap();
        assert!(no_origin.problems().join(" ").contains("origin"));
    }
}
