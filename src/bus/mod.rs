//! The bus: how stages reach each other.
//!
//! Every component talks to the others through one zenoh session per process. Inside one
//! process (`touchdown run`) zenoh delivers to local subscribers directly; between processes
//! (`touchdown stage`) it uses TCP. Publications are reliable with blocking congestion control
//! and every subscription feeds one bounded queue per component, so a slow consumer slows its
//! producers down instead of losing messages (back-pressure, nothing dropped).
//!
//! End of input: a producer that finishes publishes [`crate::msg::EndOfStream`] on its output
//! topic's root key; a consumer ends when every producer of each of its inputs has done so.
//! Bus loss: zenoh reconnects configured `connect` endpoints by itself; a consumer whose
//! producers vanish simply waits, and `SIGTERM` ends it cleanly.

pub mod topic;
pub mod zenoh;

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use topic::Topic;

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

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Peer,
            listen: default_listen(),
            connect: Vec::new(),
            multicast_scouting: false,
            startup_timeout: default_startup_timeout(),
            queue: default_queue(),
        }
    }
}

impl BusConfig {
    /// Problems with the values, each as one message.
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        for ep in self.listen.iter().chain(&self.connect) {
            if !ep.starts_with("tcp/") {
                out.push(format!(
                    "endpoint {ep:?}: only tcp/<host>:<port> is built in"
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
        out
    }
}

/// Errors of the bus.
#[derive(Debug, Error)]
pub enum BusError {
    #[error("cannot open zenoh session: {0}")]
    Open(String),
    #[error("cannot declare {what} on {key}: {why}")]
    Declare {
        what: &'static str,
        key: String,
        why: String,
    },
    #[error("cannot publish on {key}: {why}")]
    Put { key: String, why: String },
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
}
