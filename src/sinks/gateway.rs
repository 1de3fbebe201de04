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
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io};
use crate::core::msg::{
    Accuracy, Alert, AnyMessage, MsgError, Position, Prediction, PredictionError, Score, Window,
    validate_id,
};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GatewayConfig {
    /// Applications outside the pipeline that must be alive (a liveliness token on
    /// `touchdown/<site>/health/<id>`, declared after their subscriptions) before anything
    /// is forwarded, so they miss nothing.
    #[serde(default)]
    pub wait_for: Vec<String>,
}

impl GatewayConfig {
    pub fn problems(&self) -> Vec<String> {
        self.wait_for
            .iter()
            .filter_map(|id| validate_id("wait_for", id).err().map(|e| e.to_string()))
            .collect()
    }

    pub fn build(&self, _cx: &BuildCx) -> Result<Gateway, BuildError> {
        Ok(Gateway)
    }
}

pub struct Gateway;

/// The message in a payload, of the type its topic carries.
fn decode(topic: &Topic, payload: Payload) -> Result<AnyMessage, MsgError> {
    Ok(match topic {
        Topic::Position => AnyMessage::Position(payload.decode::<Position>()?),
        Topic::Window => AnyMessage::Window(payload.decode::<Window>()?),
        Topic::Prediction { .. } => AnyMessage::Prediction(payload.decode::<Prediction>()?),
        Topic::Score => AnyMessage::Score(payload.decode::<Score>()?),
        Topic::Error { .. } => AnyMessage::PredictionError(payload.decode::<PredictionError>()?),
        Topic::Accuracy => AnyMessage::Accuracy(payload.decode::<Accuracy>()?),
        Topic::Alert => AnyMessage::Alert(payload.decode::<Alert>()?),
    })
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
