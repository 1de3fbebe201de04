//! Sink `gateway`: forwards topics that travel over shared memory (iceoryx2) onto zenoh, under
//! the documented keys and JSON schemas, so that applications subscribing over zenoh see every
//! message of a site whose stages talk over shared memory. Each producer's end of stream is
//! forwarded too, after its data.
//!
//! ```toml
//! [[sinks]]
//! id = "gateway"
//! type = "gateway"
//! inputs = ["prediction/gan", "score"]
//! wait_for = ["ops-console"]   # optional: applications to wait for (their liveliness tokens)
//! ```
//! A gateway is a consumer of its inputs like any other: it gets every message, with
//! back-pressure. It must run on the host of the links it forwards. In `touchdown run` (one
//! process, every link already on zenoh) it forwards nothing and only counts.

use serde::Deserialize;
use tracing::info;

use crate::bus::{Payload, Topic};
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io};
use crate::core::msg::{AnyMessage, MsgError, validate_id};

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GatewayConfig {
    /// Applications outside the pipeline that must be alive (a liveliness token on
    /// `touchdown/<site>/health/<id>`, declared after their subscriptions) before anything
    /// is forwarded, so they miss nothing.
    #[serde(default)]
    pub wait_for: Vec<String>,
}

impl Spec for GatewayConfig {
    fn problems(&self) -> Vec<String> {
        self.wait_for
            .iter()
            .filter_map(|id| validate_id("wait_for", id).err().map(|e| e.to_string()))
            .collect()
    }

    fn accepts(&self, _t: &Topic) -> bool {
        true
    }

    fn wait_for(&self) -> &[String] {
        &self.wait_for
    }

    /// A gateway exists to put shared-memory links on zenoh.
    fn forwards_shared_memory(&self) -> bool {
        true
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for GatewayConfig {
    const TYPE: &'static str = "gateway";
    const ROLE: Role = Role::Sink;
}

impl GatewayConfig {
    pub fn build(&self, _cx: &BuildCx) -> Result<Gateway, BuildError> {
        Ok(Gateway)
    }
}

pub struct Gateway;

/// The message in a payload, of the kind its topic carries.
fn decode(topic: &Topic, payload: Payload) -> Result<AnyMessage, MsgError> {
    payload.decode_kind(topic.message_kind())
}

impl Component for Gateway {
    fn run(self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        let mut forwarded = 0u64;
        while let Some(m) = io.recv() {
            if !io.exports(m.input) {
                continue;
            }
            let Some(topic) = io.input_topic(m.input).cloned() else {
                continue;
            };
            match decode(&topic, m.payload) {
                Ok(msg) => {
                    io.export(m.input, &m.vehicle, msg.as_outgoing())?;
                    forwarded += 1;
                }
                Err(e) => io.drop_msg("malformed", e),
            }
        }
        info!(forwarded, "gateway done");
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::component::UpstreamDt;
    use crate::component::harness::{FEEDER, cx, drive_exporting};
    use crate::core::msg::Position;

    fn position(seq: u64) -> Position {
        Position {
            site: "t".into(),
            vehicle: "v".into(),
            source: "src".into(),
            frame: "site-enu".into(),
            t_ns: seq as i64 * 100_000_000,
            recv_ns: 1,
            seq,
            track: 0,
            end_of_track: false,
            x: seq as f64,
            y: 0.0,
            z: 1.0,
        }
    }

    /// Over the in-memory bus: what an exported input brings reaches the zenoh face in order,
    /// with its producer's end of stream after it; an input that is not exported is received
    /// and counted, never forwarded.
    #[test]
    fn forwards_exported_inputs_with_their_end_of_stream() {
        let inputs = [Topic::Position, Topic::Window];
        let cx = cx(Path::new("."), "gateway", &inputs, None, UpstreamDt::None);
        let gw = GatewayConfig::default().build(&cx).expect("build");
        let positions: Vec<(String, AnyMessage)> = (0..5)
            .map(|s| ("v".to_string(), AnyMessage::Position(position(s))))
            .collect();
        let fed = [(Topic::Position, positions), (Topic::Window, Vec::new())];
        let (d, faced) = drive_exporting(Box::new(gw), "t", &fed, &[true, false]).unwrap();
        d.assert_ran();
        let seqs: Vec<u64> = faced
            .data
            .iter()
            .map(|(t, v, m)| match m {
                AnyMessage::Position(p) if *t == Topic::Position && v == "v" => p.seq,
                other => panic!("forwarded {other:?} on {t}"),
            })
            .collect();
        assert_eq!(seqs, [0, 1, 2, 3, 4]);
        assert_eq!(faced.ended, [(Topic::Position, FEEDER.to_string())]);
        assert_eq!((d.counters.received, d.counters.sent), (5, 5));
    }

    #[test]
    fn an_application_id_that_is_no_id_is_refused() {
        let cfg: GatewayConfig = toml::from_str(r#"wait_for = ["ok", "a/b"]"#).unwrap();
        let p = cfg.problems();
        assert_eq!(p.len(), 1, "{p:?}");
        assert!(p[0].contains("a/b"), "{p:?}");
    }
}
