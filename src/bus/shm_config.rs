//! `[bus.iceoryx2]`: the limits of the shared-memory services of a site ([`super::iceoryx2`]).

use serde::{Deserialize, Serialize};

/// `[bus.iceoryx2]`: the limits every service of a site is created with. Every process of the
/// site must use the same values (iceoryx2 refuses to open a service with other ones).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShmConfig {
    /// Samples a subscriber's buffer holds before its producers wait (iceoryx2's default: 2).
    pub buffer: usize,
    /// Publishers per topic: the producers of a topic, one port per process (default 2).
    pub max_publishers: usize,
    /// Subscribers per topic: its consumers, and gateways (default 8).
    pub max_subscribers: usize,
    /// Processes that may open one service (default 20).
    pub max_nodes: usize,
    /// Prefix of iceoryx2's files in /dev/shm and /tmp/iceoryx2: processes with another prefix
    /// never see these.
    pub prefix: String,
}

impl Default for ShmConfig {
    fn default() -> Self {
        Self {
            buffer: 16,
            max_publishers: 8,
            max_subscribers: 16,
            max_nodes: 32,
            prefix: "td_".into(),
        }
    }
}

impl ShmConfig {
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        for (k, v) in [
            ("buffer", self.buffer),
            ("max_publishers", self.max_publishers),
            ("max_subscribers", self.max_subscribers),
            ("max_nodes", self.max_nodes),
        ] {
            if v == 0 {
                out.push(format!("iceoryx2.{k} must be > 0"));
            }
        }
        if self.prefix.is_empty()
            || self.prefix.len() > 32
            || !self
                .prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
        {
            out.push(format!(
                "iceoryx2.prefix {:?}: 1 to 32 of [A-Za-z0-9_-]",
                self.prefix
            ));
        }
        out
    }

    /// Ports of a service any producer or consumer may use (answers, receipts, wake-ups, stats):
    /// the larger of the two limits.
    pub(crate) fn control_ports(&self) -> usize {
        self.max_publishers.max(self.max_subscribers)
    }
}
