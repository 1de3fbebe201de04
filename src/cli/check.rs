//! `touchdown check PIPELINE`: parses the file, checks the wiring and builds every component
//! (without opening the bus or writing anything), so that everything `run` would refuse before
//! start is listed, each problem as `file:line:col: message`.

use std::path::Path;

use anyhow::{Result, bail};

use super::args::{PipelineArgs, load};

pub fn execute(pipeline: &Path, args: &PipelineArgs) -> Result<()> {
    let p = load(pipeline, args)?;
    let mut problems = p.build_problems();
    // Every host's bus as its processes will open it (router endpoints, TLS needs certs).
    for name in p.hosts.keys() {
        if let Err(touchdown::pipeline::PipelineError::Invalid(mut more)) =
            p.host_bus(name, &args.router)
        {
            problems.append(&mut more);
        }
    }
    if !problems.is_empty() {
        let lines: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
        bail!(
            "{} problem(s) in pipeline:\n{}",
            problems.len(),
            lines.join("\n")
        );
    }
    println!(
        "{}: ok, site {:?}, {} components",
        pipeline.display(),
        p.site,
        p.components.len()
    );
    for e in &p.components {
        let ins: Vec<String> = e.inputs.iter().map(|t| t.to_string()).collect();
        let out = e.output.as_ref().map(|t| t.to_string()).unwrap_or_default();
        println!(
            "  {:<12} {:<9} {:<10} [{}] -> {}",
            e.id,
            format!("{:?}", e.role).to_lowercase(),
            e.type_name,
            ins.join(", "),
            out
        );
    }
    for (name, h) in &p.hosts {
        println!(
            "  host {name}: {} -> router {}",
            h.components.join(", "),
            if args.router.is_empty() {
                h.router.join(", ")
            } else {
                args.router.join(", ")
            }
        );
    }
    Ok(())
}
