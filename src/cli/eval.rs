//! `touchdown eval`: every chosen model on the paper's window files, as Table 1 (and Table 2 for
//! the discriminator), with paired differences; JSON, CSV or markdown.

use std::path::Path;

use anyhow::{Context, Result, bail};

use super::args::{EvalArgs, EvalModel};
use touchdown::analysis::eval::ModelEval;
use touchdown::analysis::report::render::Format;

pub fn execute(args: EvalArgs) -> Result<()> {
    let EvalArgs {
        data,
        models,
        cv_history,
        gmr_model,
        gan_model,
        precision,
        samples,
        spread_samples,
        noise: super::args::NoiseArgs { seed, noise },
        floor_samples,
        paper,
        format,
        json,
    } = args;
    if json.is_some() && data.len() != 1 {
        bail!("--json writes one file's evaluation: give one --data");
    }
    if !(1..10).contains(&cv_history) {
        bail!("--cv-history must be in 1..=9");
    }
    let mut predictors: Vec<Box<dyn touchdown::predict::Predictor>> = Vec::new();
    for m in &models {
        match m {
            EvalModel::Cv => predictors.push(Box::new(touchdown::predict::cv::Cv {
                history: cv_history,
            })),
            EvalModel::Gmr => {
                if gmr_model.is_empty() {
                    bail!("--model gmr needs --gmr-model FILE");
                }
                for (i, path) in gmr_model.iter().enumerate() {
                    let m = touchdown::predict::gmr::model::GmrModel::load(path)?;
                    if i == 0 {
                        predictors.push(Box::new(m));
                    } else {
                        predictors.push(Box::new(Renamed {
                            name: format!("gmr {}", m.file.version),
                            inner: m,
                        }));
                    }
                }
            }
            EvalModel::Gan | EvalModel::Process | EvalModel::Floor => {}
        }
    }
    let mut gan = match (models.contains(&EvalModel::Gan), gan_model.as_deref()) {
        (false, _) => None,
        (true, None) => bail!("--model gan needs --gan-model DIR"),
        (true, Some(dir)) => Some(touchdown::predict::gan::Generator::open_in(
            dir, 1, precision,
        )?),
    };
    if samples == 0 {
        bail!("--samples must be >= 1");
    }
    // Opened once for all files: the discriminator beside the GAN's generator.
    let mut disc = gan_model
        .as_deref()
        .filter(|_| gan.is_some())
        .map(touchdown::predict::gan::Discriminator::open)
        .transpose()?;
    let floor_name = models
        .contains(&EvalModel::Floor)
        .then(|| format!("floor (median of {floor_samples})"));
    for path in &data {
        // (sampler and sample count, per-step coverage) for each sampling model.
        let mut coverage: Vec<(String, Vec<f64>)> = Vec::new();
        let (n, mut evals) = touchdown::analysis::eval::evaluate_file(path, &predictors)?;
        let trajs = touchdown::formats::window_file::read_windows(path)?;
        let mut counts = vec![samples];
        if spread_samples > 0 && spread_samples != samples {
            counts.push(spread_samples);
        }
        let mut scores = None;
        if let Some(g) = gan.as_mut() {
            for &k in &counts {
                let ge = touchdown::analysis::eval::evaluate_gan(&trajs, g, k, seed, noise)?;
                if k == samples {
                    // Table 2's comparison: the real future against continuations.
                    let mut sets: Vec<(String, Vec<_>)> = vec![
                        (
                            "truth".into(),
                            trajs
                                .iter()
                                .map(|t| touchdown::core::trajectory::split(t).1)
                                .collect(),
                        ),
                        (format!("gan (mean of {k})"), ge.mean.clone()),
                        ("gan (1 sample)".into(), ge.single.clone()),
                    ];
                    for p in &predictors {
                        sets.push((
                            p.name(),
                            trajs
                                .iter()
                                .map(|t| p.predict(&touchdown::core::trajectory::split(t).0))
                                .collect(),
                        ));
                    }
                    if let Some(d) = disc.as_mut() {
                        scores = Some(touchdown::analysis::eval::score_table(
                            path, &trajs, &sets, d,
                        )?);
                    }
                    evals.extend(ge.columns);
                }
                coverage.push((format!("gan, {k} samples"), ge.coverage90));
            }
        }
        // The simulated set's own process, for --model process and --model floor.
        let process_for = |what: &str| {
            touchdown::predict::process::Process::for_path(path, seed)
                .map(|p| touchdown::predict::process::Process { design: noise, ..p })
                .with_context(|| {
                    format!(
                        "--model {what}: {} names neither vertical nor linear",
                        path.display()
                    )
                })
        };
        if models.contains(&EvalModel::Process) {
            let p = process_for("process")?;
            for &k in &counts {
                let pe = touchdown::analysis::eval::evaluate_process(&trajs, &p, k);
                if k == samples {
                    evals.extend(pe.columns);
                }
                coverage.push((format!("process, {k} samples"), pe.coverage90));
            }
        }
        if models.contains(&EvalModel::Floor) {
            if floor_samples == 0 {
                bail!("--floor-samples must be >= 1");
            }
            let p = process_for("floor")?;
            evals.push(touchdown::analysis::eval::evaluate_floor(
                &trajs,
                &p,
                floor_samples,
            ));
        }
        if let Some(file) = &json {
            let text = json_text(path, n, &evals, &coverage)?;
            std::fs::write(file, format!("{text}\n"))
                .with_context(|| format!("--json {}", file.display()))?;
        }
        if paper {
            evals.extend(
                touchdown::analysis::eval::paper_columns(path)
                    .context("--paper: the path names none of vertical, linear, real")?,
            );
        }
        render(
            format,
            path,
            n,
            &evals,
            &coverage,
            scores.as_deref(),
            floor_name.as_deref(),
        )?;
    }
    Ok(())
}

/// One file's evaluation as `--format json` prints it.
fn json_text(
    path: &Path,
    n: usize,
    evals: &[ModelEval],
    coverage: &[(String, Vec<f64>)],
) -> Result<String> {
    Ok(serde_json::to_string_pretty(&serde_json::json!({
        "data": path,
        "trajectories": n,
        "models": evals,
        "coverage90": coverage.iter().cloned().collect::<std::collections::BTreeMap<_, _>>()
    }))?)
}

/// Prints one file's evaluation in `format`.
fn render(
    format: Format,
    path: &Path,
    n: usize,
    evals: &[ModelEval],
    coverage: &[(String, Vec<f64>)],
    scores: Option<&str>,
    floor_name: Option<&str>,
) -> Result<()> {
    match format {
        touchdown::analysis::report::render::Format::Json => {
            println!("{}", json_text(path, n, evals, coverage)?)
        }
        touchdown::analysis::report::render::Format::Csv => {
            println!("data,model,metric,mean,std,n");
            for e in evals {
                for (k, v) in e.per_point.iter().enumerate() {
                    println!(
                        "{},{},{},{},{},{}",
                        path.display(),
                        e.model,
                        k + 1,
                        v.mean,
                        v.std,
                        v.n
                    );
                }
                println!(
                    "{},{},ade,{},{},{}",
                    path.display(),
                    e.model,
                    e.ade.mean,
                    e.ade.std,
                    e.ade.n
                );
            }
        }
        touchdown::analysis::report::render::Format::Markdown => {
            println!("{}", touchdown::analysis::eval::markdown(path, n, evals));
            if let Some(t) = touchdown::analysis::eval::paired_markdown(evals, "gmr") {
                println!("{t}");
            }
            // How far each model is from the best possible point prediction.
            if let Some(t) =
                floor_name.and_then(|f| touchdown::analysis::eval::paired_markdown(evals, f))
            {
                println!("{t}");
            }
            if let Some(t) = scores {
                println!("{t}");
            }
            if !coverage.is_empty() {
                println!(
                    "Spread: per step, the share of trajectories whose truth is nearer the samples' mean than the 90th percentile (nearest rank) of the samples' own distances to it. A calibrated sampler tends to 0.90 as samples grow; with few it scores lower (the process itself, at 20, about 0.83).\n"
                );
                println!(
                    "| sampler | {} |",
                    (1..=10)
                        .map(|k| k.to_string())
                        .collect::<Vec<_>>()
                        .join(" | ")
                );
                println!("|---|{}", "---|".repeat(10));
                for (m, c) in coverage {
                    let c: Vec<String> = c.iter().map(|v| format!("{v:.2}")).collect();
                    println!("| {m} | {} |", c.join(" | "));
                }
                println!();
            }
        }
    }
    Ok(())
}

/// A further model of a kind already evaluated, in a column of its own.
struct Renamed<P> {
    name: String,
    inner: P,
}

impl<P: touchdown::predict::Predictor> touchdown::predict::Predictor for Renamed<P> {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn predict(
        &self,
        obs: &[touchdown::core::msg::Point; touchdown::core::msg::HORIZON],
    ) -> [touchdown::core::msg::Point; touchdown::core::msg::HORIZON] {
        self.inner.predict(obs)
    }
}
