//! The bus: how components reach each other, as a contract with several backends.
//!
//! A backend carries typed messages ([`crate::core::msg::Outgoing`] out, [`Payload`] in) on
//! [`Topic`]s of one site. What it must guarantee is the same for every backend, and
//! [`conformance`] tests it on each:
//! - **order per producer**: one producer's messages reach each consumer in the order sent;
//! - **back-pressure without loss**: a consumer's queue is bounded; a full queue makes the
//!   producer wait, it never drops or overwrites;
//! - **start-up handshake**: [`Bus::announce`] makes a component alive, [`Bus::await_alive`]
//!   waits for components to be, and [`Bus::await_routes`] probes a topic until every consumer
//!   has answered from its subscription (alive is not yet reachable), so nothing published after
//!   it is lost at start-up;
//! - **end of stream after all data**: [`Publish::end`] arrives after everything the producer
//!   sent before it, as [`Delivery::End`];
//! - **receipts**: a consumer confirms each end of stream once it is queued, and
//!   [`Bus::receipts`] lets the producer's process wait for them before it closes the bus;
//! - a consumer that never appears is **named** in the error ([`BusError::StartupTimeout`],
//!   [`BusError::NoRoute`]).
//!
//! The encoding belongs to the backend: [`zenoh`] sends the JSON of `schemas/wire/` with the
//! schema id in the sample's encoding (the documented wire format); [`memory`] hands the typed
//! values over as they are (one process: `in_process` takes it for the links of a
//! `touchdown run`, beside zenoh for applications).
//!
//! Bus loss: zenoh reconnects configured `connect` endpoints by itself; a consumer whose
//! producers vanish simply waits, and `SIGTERM` ends it cleanly.

pub mod conformance;
pub mod credit;
pub mod iceoryx2;
pub mod in_process;
pub mod in_process_config;
pub mod memory;
pub mod routed;
pub mod shm_config;
pub mod shm_payload;
pub mod topic;
pub mod zenoh;

use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use topic::Topic;

use crate::core::msg::{AnyMessage, Data, MsgError, Outgoing, Stats};

/// `[bus]` section of a pipeline file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    /// zenoh mode, `peer` (default) or `client` (then `connect` must name a router).
    #[serde(default)]
    pub mode: Mode,
    /// Endpoints to listen on. Default: `tcp/127.0.0.1:7447`, loopback only.
    #[serde(default = "default_listen")]
    pub listen: Vec<String>,
    /// Endpoints of other processes to connect to, e.g. `tcp/10.0.0.2:7447`.
    #[serde(default)]
    pub connect: Vec<String>,
    /// zenoh multicast scouting; off by default so nothing leaves the host unasked.
    #[serde(default)]
    pub multicast_scouting: bool,
    /// Seconds a process waits for its producers' consumers to be alive, and as long again for
    /// their answers to the producers' probes, before it fails.
    #[serde(default = "default_startup_timeout")]
    pub startup_timeout: f64,
    /// Length of each component's input queue (messages).
    #[serde(default = "default_queue")]
    pub queue: usize,
    /// Seconds between each component's stats snapshots on `stats/<component>` (0: none).
    #[serde(default = "default_stats_every")]
    pub stats_every: f64,
    /// How `touchdown stage` processes on one host reach each other: `zenoh` (default) or
    /// `iceoryx2` (shared memory). A link (a topic, its producers and its consumers) is local
    /// when all of them name the same `host`, or none names one. `touchdown run` keeps every
    /// link inside its one process.
    #[serde(default)]
    pub local: Transport,
    /// Per-link override, by topic: `[bus.links] window = "zenoh"`.
    #[serde(default)]
    pub links: BTreeMap<String, Transport>,
    /// How the links between components of one process (`touchdown run`) travel: `direct`
    /// (default: typed, straight into the consumer's queue) or `zenoh` (through the session as
    /// JSON, as between processes). Applications see the documented keys either way.
    #[serde(default)]
    pub in_process: in_process_config::InProcess,
    /// Limits of the iceoryx2 services (`[bus.iceoryx2]`).
    #[serde(default)]
    pub iceoryx2: shm_config::ShmConfig,
    /// A directory as `ops/zenoh/make-certs` writes it (relative to the pipeline file). With
    /// it, zenoh links are TLS checked against `ca.pem`; this process shows the router
    /// `<identity>.pem`/`.key` (mutual TLS) when it has them, and logs in as `<identity>`
    /// with the password in `<identity>.password`.
    #[serde(default)]
    pub certs: Option<std::path::PathBuf>,
    /// Who this process is to the router: its certificate's common name and user name.
    /// Default: the name of the host it runs (`[hosts.<name>]`).
    #[serde(default)]
    pub identity: Option<String>,
}

/// The transport of a link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    #[default]
    Zenoh,
    Iceoryx2,
}

impl std::fmt::Display for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Transport::Zenoh => "zenoh",
            Transport::Iceoryx2 => "iceoryx2",
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    #[default]
    Peer,
    Client,
}

fn default_listen() -> Vec<String> {
    vec!["tcp/127.0.0.1:7447".to_string()]
}
fn default_startup_timeout() -> f64 {
    30.0
}
fn default_queue() -> usize {
    1024
}
fn default_stats_every() -> f64 {
    1.0
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Peer,
            listen: default_listen(),
            connect: Vec::new(),
            multicast_scouting: false,
            startup_timeout: default_startup_timeout(),
            queue: default_queue(),
            stats_every: default_stats_every(),
            local: Transport::Zenoh,
            links: BTreeMap::new(),
            in_process: in_process_config::InProcess::Direct,
            iceoryx2: shm_config::ShmConfig::default(),
            certs: None,
            identity: None,
        }
    }
}

impl BusConfig {
    /// Problems with the values, each as one message.
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        for ep in &self.listen {
            if !ep.starts_with("tcp/") {
                out.push(format!(
                    "listen endpoint {ep:?}: a touchdown process listens on tcp/<host>:<port> only (TLS belongs on the router)"
                ));
            }
        }
        for ep in &self.connect {
            if ep.starts_with("tls/") {
                if self.certs.is_none() {
                    out.push(format!(
                        "endpoint {ep:?}: tls/ needs certs = \"<dir of ops/zenoh/make-certs>\""
                    ));
                }
            } else if !ep.starts_with("tcp/") {
                out.push(format!(
                    "endpoint {ep:?}: only tcp/<host>:<port> and tls/<host>:<port> are built in"
                ));
            }
        }

        if self.mode == Mode::Client && self.connect.is_empty() {
            out.push("mode = \"client\" needs at least one connect endpoint".into());
        }
        if self.startup_timeout.is_nan() || self.startup_timeout <= 0.0 {
            out.push(format!(
                "startup_timeout = {} must be > 0",
                self.startup_timeout
            ));
        }
        if self.queue == 0 {
            out.push("queue must be > 0".into());
        }
        if !(self.stats_every >= 0.0 && self.stats_every.is_finite()) {
            out.push(format!("stats_every = {} must be >= 0", self.stats_every));
        }
        for topic in self.links.keys() {
            if let Err(e) = topic.parse::<Topic>() {
                out.push(format!("links.{topic:?}: {e}"));
            }
        }
        out.extend(self.iceoryx2.problems());
        out
    }
}

/// Errors of the bus.
#[derive(Debug, Error)]
pub enum BusError {
    // zenoh's own error is kept, typed, as `reason`, and written into the message: as a
    // `#[source]` the terminal's error chain would print zenoh's chain a second and third time.
    #[error("cannot open zenoh session: {reason}")]
    Open { reason: BackendError },
    /// A value of the session's config that zenoh refused.
    #[error("cannot open zenoh session: config {key} = {value}: {reason}")]
    Config {
        key: String,
        value: String,
        reason: BackendError,
    },
    /// A zenoh JSON5 config file that cannot be loaded.
    #[error("cannot open zenoh session: {path}: {reason}")]
    ConfigFile {
        path: std::path::PathBuf,
        reason: BackendError,
    },
    #[error(
        "cannot open zenoh session: certs = {certs} but no identity: set bus.identity, or run a host's share (--host)"
    )]
    NoIdentity { certs: std::path::PathBuf },
    #[error("cannot open zenoh session: {path} is missing (make it with ops/zenoh/make-certs)")]
    MissingCredential { path: std::path::PathBuf },
    #[error("cannot open zenoh session: {path}: {reason}")]
    PasswordFile {
        path: std::path::PathBuf,
        reason: std::io::Error,
    },
    /// zenoh refused the password (the value is never printed).
    #[error("cannot open zenoh session: the password of {path}: {reason}")]
    Password {
        path: std::path::PathBuf,
        reason: BackendError,
    },
    /// The backend's own error is kept as the source, its type intact.
    #[error("cannot declare {what} on {key}: {source}")]
    Declare {
        what: &'static str,
        key: String,
        #[source]
        source: BackendError,
    },
    #[error("cannot publish on {key}: {source}")]
    Put {
        key: String,
        #[source]
        source: BackendError,
    },
    #[error("consumers not alive after {secs} s: {missing:?} (start them, or check bus.connect)")]
    StartupTimeout { secs: f64, missing: Vec<String> },
    #[error(
        "consumers of {topic} alive but not reached by its data after {secs} s: {missing:?} (connect this process to theirs directly: zenoh peers do not route for each other)"
    )]
    NoRoute {
        secs: f64,
        topic: String,
        missing: Vec<String>,
    },
    #[error(
        "{topic} has no shared-memory layout: link it over zenoh ([bus.links] \"{topic}\" = \"zenoh\")"
    )]
    NoSharedMemory { topic: String },
    /// A gateway asked a backend that reaches no application to forward `topic`.
    #[error(
        "the {backend} bus has no zenoh face to forward {topic} to (a gateway needs zenoh beside shared memory)"
    )]
    NoFace {
        backend: &'static str,
        topic: String,
    },
}

/// A backend's error (zenoh's, iceoryx2's), kept as it came.
pub type BackendError = Box<dyn std::error::Error + Send + Sync>;

/// A message as a backend delivered it: still encoded (zenoh's JSON), or the value itself.
#[derive(Debug, Clone)]
pub enum Payload {
    /// The wire JSON of `schemas/wire/`.
    Json(Vec<u8>),
    /// A value handed over in memory (boxed: a prediction is large, JSON bytes are not).
    Value(Box<AnyMessage>),
}

impl Payload {
    /// The message, if it is one of kind `kind`.
    pub fn decode_kind(self, kind: crate::core::msg::Kind) -> Result<AnyMessage, MsgError> {
        match self {
            Payload::Json(bytes) => kind.decode(&bytes),
            Payload::Value(v) if v.kind() == kind => Ok(*v),
            Payload::Value(v) => Err(MsgError::Malformed {
                schema: kind.schema(),
                why: format!("a {} message", v.schema()),
            }),
        }
    }

    /// The message, if it is one of type `M`.
    pub fn decode<M: Data>(self) -> Result<M, MsgError> {
        match self {
            Payload::Json(bytes) => M::decode(&bytes),
            Payload::Value(v) => {
                let schema = v.schema();
                M::from_any(*v).ok_or_else(|| MsgError::Malformed {
                    schema: M::SCHEMA,
                    why: format!("a {schema} message"),
                })
            }
        }
    }
}

/// What a subscription puts into its component's queue.
#[derive(Debug, Clone)]
pub enum Delivery {
    /// A message about `vehicle`, on input `input` (pipeline order).
    Data {
        input: usize,
        vehicle: String,
        payload: Payload,
        /// When it reached this process: how long it then waits is the consumer's lag.
        arrived: std::time::Instant,
    },
    /// `producer` has ended on input `input`: everything it sent is queued before this.
    End { input: usize, producer: String },
}

/// Something a backend keeps declared until it is dropped (a subscription, a liveliness token).
pub type Declared = Box<dyn Send>;

/// One process's (or one session's) bus on one site.
pub trait Bus: Send + Sync {
    /// The backend's name, for logs and test reports.
    fn name(&self) -> &'static str;

    /// Subscribes `topic` for component `consumer`: every message goes into `queue` tagged with
    /// `input`, waiting while the queue is full (the back-pressure). Probes of the topic's
    /// producers are answered here and never reach the queue; an end of stream is queued and
    /// then confirmed to its producer.
    fn subscribe(
        &self,
        topic: &Topic,
        consumer: &str,
        input: usize,
        queue: flume::Sender<Delivery>,
    ) -> Result<Declared, BusError>;

    /// A publisher of `topic`, waited for by nobody (tests, tools, applications' feeds).
    fn publisher(&self, topic: &Topic) -> Result<Box<dyn Publish>, BusError>;

    /// Component `producer`'s publisher of `topic`, whose messages every one of `consumers`
    /// must take: the producer waits while one of them is behind (the back-pressure). Backends
    /// whose subscriptions make the producer wait by themselves use [`Bus::publisher`].
    fn output(
        &self,
        topic: &Topic,
        producer: &str,
        consumers: &BTreeSet<String>,
    ) -> Result<Box<dyn Publish>, BusError> {
        let _ = (producer, consumers);
        self.publisher(topic)
    }

    /// Declares `component` alive while the returned value lives.
    fn announce(&self, component: &str) -> Result<Declared, BusError>;

    /// Waits until every component in `ids` is alive, or fails naming those that are not.
    fn await_alive(&self, ids: &BTreeSet<String>, timeout: Duration) -> Result<(), BusError>;

    /// Probes `topic` as `producer` until every one of `consumers` has answered from its
    /// subscription, or fails naming those that have not.
    fn await_routes(
        &self,
        topic: &Topic,
        producer: &str,
        consumers: &BTreeSet<String>,
        timeout: Duration,
    ) -> Result<(), BusError>;

    /// Starts collecting `consumers`' receipts of `producer`'s end of stream. Declared before
    /// the producer starts, so none is missed.
    fn receipts(
        &self,
        producer: &str,
        consumers: BTreeSet<String>,
    ) -> Result<Box<dyn Receipts>, BusError>;

    /// Publishes a component's counters on its stats key. Must never wait for a reader: a
    /// snapshot a slow reader cannot take is dropped.
    fn publish_stats(&self, stats: &Stats) -> Result<(), BusError>;

    /// For a gateway: a publisher of `topic` on the bus's zenoh face, where applications outside
    /// the pipeline see it under the documented keys and schemas; `None` when the topic travels
    /// over zenoh here already (they see it without a gateway).
    fn export(&self, topic: &Topic) -> Result<Option<Box<dyn Publish>>, BusError> {
        let _ = topic;
        Ok(None)
    }

    /// For a gateway: receipts, on the zenoh face, of `producer`'s end of stream forwarded to
    /// applications outside the pipeline (`consumers`), which confirm it as a component does.
    fn export_receipts(
        &self,
        producer: &str,
        consumers: BTreeSet<String>,
    ) -> Result<Box<dyn Receipts>, BusError> {
        self.receipts(producer, consumers)
    }

    /// Closes the bus; what is still in flight may be dropped (wait for receipts first).
    fn close(&self);
}

/// A component's output on one topic, one key per vehicle.
pub trait Publish: Send {
    fn topic(&self) -> &Topic;
    /// Sends `msg` about `vehicle`, waiting under back-pressure.
    fn put(&mut self, vehicle: &str, msg: Outgoing<'_>) -> Result<(), BusError>;
    /// Ends `producer`'s stream on this topic.
    fn end(&mut self, producer: &str) -> Result<(), BusError>;
}

/// Receipts of one producer's end of stream.
pub trait Receipts: Send {
    /// Waits until every consumer has confirmed, or `timeout`; returns those that did not.
    fn wait(self: Box<Self>, timeout: Duration) -> Vec<String>;
}

/// The schema id of a topic's messages.
pub fn schema_of(topic: &Topic) -> &'static str {
    topic.message_kind().schema()
}
