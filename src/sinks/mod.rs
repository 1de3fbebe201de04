//! Sinks: components that take topics out of the pipeline.
//!
//! One file per sink `type`; this registry maps the name to its config and builder.

pub mod gateway;
pub mod parquet;

use crate::component::{BuildCx, BuildError, Component};

#[derive(Debug, Clone)]
pub enum SinkConfig {
    Parquet(parquet::ParquetConfig),
    Gateway(gateway::GatewayConfig),
}

impl SinkConfig {
    pub const TYPES: &'static [&'static str] = &["parquet", "gateway"];

    pub fn parse(type_name: &str, t: toml::Table) -> Result<Self, String> {
        let v = toml::Value::Table(t);
        match type_name {
            "parquet" => v
                .try_into()
                .map(Self::Parquet)
                .map_err(|e| e.message().to_string()),
            "gateway" => v
                .try_into()
                .map(Self::Gateway)
                .map_err(|e| e.message().to_string()),
            other => Err(format!(
                "unknown sink type {other:?} (known: {:?})",
                Self::TYPES
            )),
        }
    }

    pub fn problems(&self) -> Vec<String> {
        match self {
            Self::Parquet(c) => c.problems(),
            Self::Gateway(c) => c.problems(),
        }
    }

    /// A gateway forwards its inputs onto zenoh.
    pub fn is_gateway(&self) -> bool {
        matches!(self, Self::Gateway(_))
    }

    /// Applications outside the pipeline this sink waits for.
    pub fn wait_for(&self) -> &[String] {
        match self {
            Self::Gateway(c) => &c.wait_for,
            Self::Parquet(_) => &[],
        }
    }

    pub fn build(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(match self {
            Self::Parquet(c) => Box::new(c.build(cx)?),
            Self::Gateway(c) => Box::new(c.build(cx)?),
        })
    }
}
