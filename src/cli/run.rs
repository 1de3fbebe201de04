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
    host: Option<&str>,
    summary_json: Option<&Path>,
) -> Result<()> {
    let mut p = load(pipeline, args)?;
    // A placed component runs with its host's bus (client of the host's router, as the host).
    let placed = only.and_then(|id| p.entry(id)).and_then(|e| e.host.clone());
    let host = host
        .map(str::to_string)
        .or(if p.hosts.is_empty() { None } else { placed });
    match (&host, only) {
        (Some(h), _) => p.bus = p.host_bus(h, &args.router)?,
        (None, _) if !args.router.is_empty() => {
            anyhow::bail!(
                "--router needs a placement ([hosts] in the pipeline) and --host or a placed component"
            )
        }
        _ => {}
    }
    let reports = match (host.as_deref(), only) {
        (Some(h), None) => touchdown::runtime::run_host(&p, h)?,
        (_, only) => touchdown::runtime::run(&p, only)?,
    };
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
