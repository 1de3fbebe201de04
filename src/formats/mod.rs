//! The file and wire formats touchdown reads and writes: flight logs and window files (the
//! offline data), the Arrow tables of bus messages that the Parquet sink writes and reports
//! read, and the live sources' wire formats (MAVLink frames and `.tlog`s).

pub mod flight_log;
pub mod journal;
pub mod mavlink_wire;
pub mod message_tables;
pub mod schemas;
pub mod window_file;

use std::path::{Path, PathBuf};

use thiserror::Error;

/// A file that cannot be read or written as its format says.
#[derive(Debug, Error)]
pub enum FormatError {
    #[error("{path}: {why}")]
    File { path: PathBuf, why: String },
    /// Data files that are window files and flight logs at once.
    #[error("the data mixes window files and flight logs")]
    Mixed,
}

pub(crate) fn file_err(path: &Path, why: impl ToString) -> FormatError {
    FormatError::File {
        path: path.to_path_buf(),
        why: why.to_string(),
    }
}
