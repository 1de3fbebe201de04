//! Sources: components that bring positions into the pipeline.
//!
//! One file per source `type`; this registry maps the name to its config and builder.

pub mod admission;
pub mod mavlink;
pub mod natnet;
pub mod replay;
pub mod simulate;

use crate::component::{BuildCx, BuildError, Component};

#[derive(Debug, Clone)]
pub enum SourceConfig {
    Replay(replay::ReplayConfig),
    Simulate(simulate::SimulateConfig),
    Mavlink(Box<mavlink::MavlinkConfig>),
    Natnet(Box<natnet::NatnetConfig>),
}

impl SourceConfig {
    pub const TYPES: &'static [&'static str] = &["replay", "simulate", "mavlink", "natnet"];

    pub fn parse(type_name: &str, t: toml::Table) -> Result<Self, String> {
        let v = toml::Value::Table(t);
        let e = |e: toml::de::Error| e.message().to_string();
        match type_name {
            "replay" => v.try_into().map(Self::Replay).map_err(e),
            "simulate" => v.try_into().map(Self::Simulate).map_err(e),
            "mavlink" => v.try_into().map(|c| Self::Mavlink(Box::new(c))).map_err(e),
            "natnet" => v.try_into().map(|c| Self::Natnet(Box::new(c))).map_err(e),
            other => Err(format!(
                "unknown source type {other:?} (known: {:?})",
                Self::TYPES
            )),
        }
    }

    pub fn problems(&self) -> Vec<String> {
        match self {
            Self::Replay(c) => c.problems(),
            Self::Simulate(c) => c.problems(),
            Self::Mavlink(c) => c.problems(),
            Self::Natnet(c) => c.problems(),
        }
    }

    pub fn build(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(match self {
            Self::Replay(c) => Box::new(c.build(cx)?),
            Self::Simulate(c) => Box::new(c.build(cx)?),
            Self::Mavlink(c) => Box::new(c.build(cx)?),
            Self::Natnet(c) => Box::new(c.build(cx)?),
        })
    }
}
