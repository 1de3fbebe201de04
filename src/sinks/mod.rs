//! Sinks: components that take topics out of the pipeline.
//!
//! One file per sink `type`; this registry maps the name to its config and builder.

pub mod parquet;

use crate::component::{BuildCx, BuildError, Component};

#[derive(Debug, Clone)]
pub enum SinkConfig {
    Parquet(parquet::ParquetConfig),
}

impl SinkConfig {
    pub const TYPES: &'static [&'static str] = &["parquet"];

    pub fn parse(type_name: &str, t: toml::Table) -> Result<Self, String> {
        let v = toml::Value::Table(t);
        match type_name {
            "parquet" => v
                .try_into()
                .map(Self::Parquet)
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
        }
    }

    pub fn build(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(match self {
            Self::Parquet(c) => Box::new(c.build(cx)?),
        })
    }
}
