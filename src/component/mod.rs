//! The component contract: what every source, stage and sink is to the runtime, what it is
//! told when it is built ([`BuildCx`]), and its view of the bus when it runs ([`Io`]).
//!
//! `build()` is the only way from a config to a running component, and it neither opens the bus
//! nor writes anything: `touchdown check` builds every component of a pipeline to find what
//! `run` would refuse, and `touchdown stage` builds only its own.

mod batch;
mod context;
pub mod harness;
mod io;
pub mod spec;

use std::path::PathBuf;

use thiserror::Error;

pub use batch::BatchTimer;
pub use context::{BuildCx, UpstreamDt};
pub use io::{Counters, Incoming, Io, Probe, Recv};

use crate::bus::{BusError, Topic};
use crate::formats::FormatError;
use crate::predict::gmr::model::ModelError;
use crate::predict::onnx::OnnxError;

/// A built component, ready to run on its own thread.
///
/// `run` returns at end of input (every producer of every input has ended) or when stopped;
/// the runtime then publishes end of stream on its output.
pub trait Component: Send {
    fn run(self: Box<Self>, io: &mut Io) -> Result<(), ComponentError>;
}

/// Errors that stop a component.
#[derive(Debug, Error)]
pub enum ComponentError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("{path}: {why}")]
    File { path: PathBuf, why: String },
    #[error(transparent)]
    Model(#[from] OnnxError),
    /// A socket that could not be opened or used: what was asked (`bind`, `join multicast
    /// group`, …), on which address, and the system's answer.
    #[error("cannot {what} {addr}: {source}")]
    Net {
        what: &'static str,
        addr: String,
        #[source]
        source: std::io::Error,
    },
    #[error("panicked")]
    Panicked,
}

/// Errors of `build()`: a component that cannot start, before anything runs. Each says what is
/// wrong once; the caller adds which component.
#[derive(Debug, Error)]
pub enum BuildError {
    #[error("{path}: {why}")]
    File { path: PathBuf, why: String },
    #[error(transparent)]
    Flights(#[from] FormatError),
    /// A GMR model file that does not load.
    #[error(transparent)]
    GmrModel(#[from] ModelError),
    /// An ONNX model that does not open, or whose inputs, outputs or metadata are not what the
    /// stage runs (also: ONNX Runtime's library is missing).
    #[error(transparent)]
    ModelInterface(#[from] OnnxError),
    #[error("model {} has dt = {model_dt} s but the window stage feeding this stage has dt = {stage_dt} s", model.display())]
    DtMismatch {
        model: PathBuf,
        model_dt: f64,
        stage_dt: f64,
    },
    #[error("model {} was trained on windows without a fixed time step; it cannot run on live windows", model.display())]
    NoFixedStep { model: PathBuf },
    #[error("no window stage produces {input}")]
    NoWindowStage { input: Topic },
    #[error("window stages producing {input} disagree on dt: {dts:?}")]
    WindowStagesDisagree { input: Topic, dts: Vec<f64> },
    #[error("{type_name} needs output = \"prediction/<model>\"")]
    OutputNaming { type_name: String },
    #[error("{type_name} needs \"{want}\" as its first input")]
    FirstInput {
        type_name: String,
        want: &'static str,
    },
    #[error("{type_name} needs inputs {want}")]
    Inputs {
        type_name: String,
        want: &'static str,
    },
    /// A config value the component cannot use, named by its key.
    #[error("{key}: {why}")]
    Config { key: &'static str, why: String },
    /// A config value `problems()` would have refused (a config built without a pipeline).
    #[error("{key} = {value} must be in {range}")]
    OutOfRange {
        key: &'static str,
        value: String,
        range: &'static str,
    },
}
