//! `touchdown report DIR`: per-model, per-point displacement error from a Parquet sink's
//! directory, and optionally its plot.

use std::path::Path;

use anyhow::{Context, Result};

use touchdown::analysis::report::render::Format;

pub fn execute(dir: &Path, format: Format, plot: Option<&Path>, examples: usize) -> Result<()> {
    let r = touchdown::analysis::report::compute(dir, examples)?;
    print!(
        "{}",
        touchdown::analysis::report::render::render(&r, format)
    );
    if let Some(png) = plot {
        touchdown::analysis::report::plot::plot(&r, png)
            .map_err(anyhow::Error::msg)
            .context("drawing the plot")?;
        eprintln!("plot written to {}", png.display());
    }
    Ok(())
}
