//! `touchdown recover DIR`: turns what killed Parquet sinks journaled into Parquet files.

use std::path::Path;

use anyhow::{Context, Result};
use touchdown::sinks::parquet::{default_writer_props, recover};

pub fn execute(dir: &Path) -> Result<()> {
    anyhow::ensure!(dir.is_dir(), "{} is not a directory", dir.display());
    let done = recover(dir, None, &default_writer_props())
        .with_context(|| format!("recovering {}", dir.display()))?;
    for r in &done {
        let torn = if r.torn {
            " (the journal ended inside a batch: rows after its last complete batch were lost)"
        } else {
            ""
        };
        println!("{}: {} rows{torn}", r.path.display(), r.rows);
    }
    let rows: usize = done.iter().map(|r| r.rows).sum();
    println!("recovered {} files, {rows} rows", done.len());
    Ok(())
}
