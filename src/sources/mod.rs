//! Sources: components that bring positions into the pipeline.
//!
//! One file per source `type`; each declares its type, config and
//! capabilities there; [`REGISTRY`] lists them.

pub mod admission;
pub mod mavlink;
pub mod natnet;
pub mod replay;
pub mod simulate;

use crate::component::spec::Registration;

/// Every source type, one line each: its file declares the rest (`impl Spec`, `impl Declare`).
pub const REGISTRY: &[Registration] = &[
    Registration::of::<replay::ReplayConfig>(),
    Registration::of::<simulate::SimulateConfig>(),
    Registration::of::<mavlink::MavlinkConfig>(),
    Registration::of::<natnet::NatnetConfig>(),
];
