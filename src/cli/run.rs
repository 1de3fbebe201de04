//! `touchdown run` (every component in this process) and `touchdown stage ID` (one of them):
//! load, run until every component ends, print the counters.

use std::path::Path;

use anyhow::{Context, Result};

use super::args::{PipelineArgs, load};
use touchdown::runtime::ComponentReport;

pub fn execute(
    pipeline: &Path,
    args: &PipelineArgs,
    only: Option<&str>,
    summary_json: Option<&Path>,
) -> Result<()> {
    let p = load(pipeline, args)?;
    let reports = touchdown::runtime::run(&p, only)?;
    summarize(&reports, summary_json)
}

fn summarize(reports: &[ComponentReport], json: Option<&Path>) -> Result<()> {
    eprintln!(
        "{:<14} {:<10} {:>10} {:>10} {:>8}  dropped",
        "component", "type", "received", "sent", "seconds"
    );
    for r in reports {
        eprintln!(
            "{:<14} {:<10} {:>10} {:>10} {:>8.2}  {:?}",
            r.id, r.type_name, r.counters.received, r.counters.sent, r.seconds, r.counters.dropped
        );
    }
    if let Some(path) = json {
        std::fs::write(path, serde_json::to_string_pretty(reports)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
