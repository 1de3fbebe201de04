//! touchdown: streaming landing-trajectory prediction for UAS at vertiports.
//!
//! Sources publish positions; the window stage resamples each vehicle's track; predictor stages
//! answer every window; sinks keep it all in Parquet; `report` measures the errors. Components
//! talk over a bus ([`bus`]: zenoh key expressions, see [`bus::topic`]), and a pipeline file
//! (see [`pipeline`]) says which run and how they connect.
//!
//! Layers, from the bottom up; a module uses only its own layer and those below (the test
//! `layers` checks every path):
//!
//! | layer | modules | what it holds |
//! |---|---|---|
//! | core | [`core`] | messages, trajectories and their statistics, sampling designs, the resampler |
//! | formats | [`formats`] | flight logs, window files, Arrow tables of bus messages |
//! | models | [`predict`] | every model's math (cv, GMR, GAN through ONNX, the simulated process), the simulator, the window stage's core |
//! | bus | [`bus`] | the bus contract and its backends (zenoh, iceoryx2 shared memory, in-memory) |
//! | component | [`component`] | the component contract: build context, registration ([`component::Spec`]), a component's view of the bus |
//! | components | [`sources`], [`stages`], [`sinks`] | one file per component type, its config and registration beside it |
//! | pipeline | [`pipeline`] | pipeline files: parse, check, build |
//! | runtime | [`runtime`] | running components on a bus |
//! | analysis, tools | [`analysis`], [`tools`] | eval, labelled sets, fits, calibration, alerts, report; `watch`, `mavsim` |
//! | benchmarks | [`bench`] | every `touchdown bench` measurement |
//!
//! The binary (`main.rs`, `cli/`) sits on top: one file per verb.

pub mod analysis;
pub mod bench;
pub mod bus;
pub mod component;
pub mod core;
pub mod formats;
pub mod pipeline;
pub mod predict;
pub mod runtime;
pub mod sinks;
pub mod sources;
pub mod stages;
pub mod tools;

#[cfg(test)]
mod layers;
