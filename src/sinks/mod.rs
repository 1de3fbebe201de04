//! Sinks: components that take topics out of the pipeline.
//!
//! One file per sink `type`; each declares its type, config and
//! capabilities there; [`REGISTRY`] lists them.

pub mod gateway;
pub mod parquet;

use crate::component::spec::Registration;

/// Every sink type, one line each: its file declares the rest (`impl Spec`, `impl Declare`).
pub const REGISTRY: &[Registration] = &[
    Registration::of::<parquet::ParquetConfig>(),
    Registration::of::<gateway::GatewayConfig>(),
];
