//! Benchmarks: each `touchdown bench` measurement in its own file, printing figures (medians
//! and ratios measured side by side in one run), never asserting a time. Paths come from their
//! arguments; processes they start are the `touchdown` binary they are given.

pub mod bus;
pub mod conflict;
pub mod hop;
pub mod mavlink;
pub mod pipeline;
pub mod slow_client;
pub mod soak;

use std::time::Instant;

use crate::bus::BusError;
use crate::formats::message_tables::TableError;

/// What stops a benchmark that runs `touchdown` processes (`bench slow-client`, `bench soak`).
#[derive(Debug, thiserror::Error)]
pub enum ProcessBenchError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Table(#[from] TableError),
    #[error("{0}")]
    Run(String),
}

/// The value at quantile `q` of `sorted` (nearest rank), NaN when it is empty.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Median of a non-empty slice.
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

/// Items in one timed run at batch size `b`: about 2048, a whole number of batches.
pub fn run_length(b: usize) -> usize {
    (b * (2048 / b.max(1)).max(1)).max(b)
}

/// The median over `repeat` runs of `run`'s seconds per item, `items` items a run.
pub fn median_per_item<E>(
    repeat: usize,
    items: usize,
    mut run: impl FnMut() -> Result<(), E>,
) -> Result<f64, E> {
    let mut per_item = Vec::with_capacity(repeat);
    for _ in 0..repeat {
        let t = Instant::now();
        run()?;
        per_item.push(t.elapsed().as_secs_f64() / items.max(1) as f64);
    }
    Ok(median(&per_item))
}
