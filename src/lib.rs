//! touchdown: streaming landing-trajectory prediction for UAS at vertiports.
//!
//! Sources publish positions; the window stage resamples each vehicle's track; predictor stages
//! answer every window; sinks keep it all in Parquet; `report` measures the errors. Components
//! talk over zenoh key expressions (see [`bus::topic`]), and a pipeline file (see [`pipeline`])
//! says which run and how they connect.

pub mod bench;
pub mod bus;
pub mod component;
pub mod data;
pub mod dataset;
pub mod eval;
pub mod gan;
pub mod gmr;
pub mod msg;
pub mod onnx;
pub mod pipeline;
pub mod process;
pub mod report;
pub mod resample;
pub mod runtime;
pub mod sampling;
pub mod sinks;
pub mod sources;
pub mod stages;
pub mod stats;
pub mod tables;
