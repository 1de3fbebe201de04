//! What every source, stage and sink is to the runtime.

use std::path::PathBuf;

use thiserror::Error;

use crate::bus::BusError;
use crate::runtime::Io;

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
    #[error("{0}")]
    Failed(String),
}

/// Errors of `build()`: a component that cannot start, before anything runs.
#[derive(Debug, Error)]
pub enum BuildError {
    #[error("{path}: {why}")]
    File { path: PathBuf, why: String },
    #[error("{0}")]
    Invalid(String),
}
