//! `touchdown conflicts eval`: a conflict pipeline run on a log of encounters, each model's
//! alerts scored against the truth of the recorded tracks.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, anyhow};
use touchdown::analysis::conflict_eval::{Context, evaluate, markdown};
use touchdown::analysis::encounter::truth;
use touchdown::core::msg::{Conflict, Prediction};
use touchdown::formats::flight_log::read_flights;
use touchdown::formats::message_tables::read_table;
use touchdown::pipeline::{Override, Pipeline};
use touchdown::stages::conflict::ConflictConfig;

use super::args::ConflictsCommand;

/// The `conflict` stage's config in a pipeline file.
pub fn conflict_config(pipeline: &Path) -> Result<ConflictConfig> {
    let p = Pipeline::load(pipeline, &[])?;
    p.components
        .iter()
        .find_map(|e| {
            let any: &dyn std::any::Any = &*e.config;
            any.downcast_ref::<ConflictConfig>().cloned()
        })
        .ok_or_else(|| anyhow!("{} has no conflict stage", pipeline.display()))
}

/// A log's scenarios file: `x.parquet` → `x.scenarios.csv`.
pub fn scenarios_path(log: &Path) -> PathBuf {
    log.with_extension("scenarios.csv")
}

/// Each vehicle's scenario, from a scenarios file (every vehicle its own when there is none).
fn scenarios(path: &Path) -> Result<HashMap<String, String>> {
    let mut out = HashMap::new();
    if !path.exists() {
        return Ok(out);
    }
    let mut r = csv::Reader::from_path(path).with_context(|| path.display().to_string())?;
    for row in r.deserialize::<BTreeMap<String, String>>() {
        let row = row.with_context(|| path.display().to_string())?;
        let get = |k: &str| {
            row.get(k)
                .cloned()
                .ok_or_else(|| anyhow!("{}: no column {k:?}", path.display()))
        };
        let s = get("scenario")?;
        out.insert(get("vehicle_a")?, s.clone());
        out.insert(get("vehicle_b")?, s);
    }
    Ok(out)
}

fn absolute(p: &Path) -> Result<PathBuf> {
    Ok(if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir()?.join(p)
    })
}

pub fn execute(what: ConflictsCommand) -> Result<()> {
    let ConflictsCommand::Eval {
        log,
        pipeline,
        out,
        record,
        truth_dt,
        no_curve,
        json,
    } = what;
    let cfg = conflict_config(&pipeline)?;
    let record = match record {
        Some(r) => r,
        None => {
            let out = absolute(&out)?;
            if out.exists() {
                std::fs::remove_dir_all(&out).with_context(|| out.display().to_string())?;
            }
            let set = |s: String| -> Result<Override> { Ok(s.parse()?) };
            let p = Pipeline::load(
                &pipeline,
                &[
                    set(format!(
                        "replay.path={:?}",
                        absolute(&log)?.display().to_string()
                    ))?,
                    set(format!("parquet.dir={:?}", out.display().to_string()))?,
                    set("bus.listen=[]".into())?,
                ],
            )?;
            eprintln!("running {} on {}", pipeline.display(), log.display());
            touchdown::runtime::run(&p, None)?;
            out
        }
    };
    let flights = read_flights(&log, &[])?.flights;
    let predictions: Vec<Prediction> = read_table(&record)?;
    let conflicts: Vec<Conflict> = read_table(&record)?;
    let truth = truth(&flights, &cfg.volume(), truth_dt);
    let of = scenarios(&scenarios_path(&log))?;
    let scenario_of = |v: &str| of.get(v).cloned().unwrap_or_else(|| v.to_string());
    let mut hours = BTreeMap::new();
    for f in &flights {
        let (a, b) = (
            f.samples.iter().map(|s| s.0).fold(f64::INFINITY, f64::min),
            f.samples
                .iter()
                .map(|s| s.0)
                .fold(f64::NEG_INFINITY, f64::max),
        );
        if a.is_finite() && b.is_finite() {
            *hours.entry(scenario_of(&f.id)).or_insert(0.0) += (b - a) / 3600.0;
        }
    }
    let cx = Context {
        truth: &truth,
        scenario_of: &scenario_of,
        hours,
    };
    let e = evaluate(&cfg, &predictions, &conflicts, &cx, !no_curve);
    print!("{}", markdown(&e));
    if let Some(j) = json {
        std::fs::write(&j, serde_json::to_string_pretty(&e)?)?;
    }
    Ok(())
}
