//! The `touchdown` binary: parses arguments, sets up logging, dispatches.

mod cli;

use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Parser;
use tracing_subscriber::EnvFilter;

use cli::{BenchCommand, Cli, Command, EvalModel, FlightsCommand, PipelineArgs};

mod commands;
use touchdown::pipeline::{Override, Pipeline};
use touchdown::runtime::ComponentReport;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_env("TOUCHDOWN_LOG")
                .unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    match dispatch(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn overrides(args: &PipelineArgs) -> Vec<Override> {
    let mut ov = args.set.clone();
    let list =
        |v: &[String]| toml::Value::Array(v.iter().cloned().map(toml::Value::String).collect());
    if args.no_listen {
        ov.push(Override {
            target: Some("bus".into()),
            key: "listen".into(),
            value: list(&[]),
        });
    } else if !args.listen.is_empty() {
        ov.push(Override {
            target: Some("bus".into()),
            key: "listen".into(),
            value: list(&args.listen),
        });
    }
    ov
}

fn load(path: &Path, args: &PipelineArgs) -> Result<Pipeline> {
    let mut p = Pipeline::load(path, &overrides(args))?;
    p.bus.connect.extend(args.connect.iter().cloned());
    Ok(p)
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

fn dispatch(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run {
            pipeline,
            args,
            summary_json,
        } => {
            let p = load(&pipeline, &args)?;
            let reports = touchdown::runtime::run(&p, None)?;
            summarize(&reports, summary_json.as_deref())
        }
        Command::Stage {
            id,
            pipeline,
            args,
            summary_json,
        } => {
            let p = load(&pipeline, &args)?;
            let reports = touchdown::runtime::run(&p, Some(&id))?;
            summarize(&reports, summary_json.as_deref())
        }
        Command::Check { pipeline, args } => {
            let p = load(&pipeline, &args)?;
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
            Ok(())
        }
        Command::Report {
            dir,
            format,
            plot,
            examples,
        } => {
            let r = touchdown::report::compute(&dir, examples)?;
            print!("{}", touchdown::report::render::render(&r, format));
            if let Some(png) = plot {
                touchdown::report::plot::plot(&r, &png)
                    .map_err(anyhow::Error::msg)
                    .context("drawing the plot")?;
                eprintln!("plot written to {}", png.display());
            }
            Ok(())
        }
        Command::Fit { what } => commands::fit(what),
        Command::Bench {
            what:
                BenchCommand::Gan {
                    model,
                    data,
                    samples,
                    batch,
                    repeat,
                    python,
                },
        } => commands::bench_gan(&model, &data, samples, &batch, repeat, python.as_deref()),
        Command::Bench {
            what:
                BenchCommand::Score {
                    model,
                    data,
                    batch,
                    repeat,
                },
        } => commands::bench_score(&model, &data, &batch, repeat),
        Command::Bench {
            what:
                BenchCommand::Gmr {
                    model,
                    data,
                    batch,
                    repeat,
                    python,
                },
        } => commands::bench_gmr(&model, &data, &batch, repeat, python.as_deref()),
        Command::Eval {
            data,
            models,
            cv_history,
            gmr_model,
            gan_model,
            samples,
            spread_samples,
            seed,
            noise,
            floor_samples,
            paper,
            format,
        } => {
            if !(1..10).contains(&cv_history) {
                bail!("--cv-history must be in 1..=9");
            }
            let mut predictors: Vec<Box<dyn touchdown::eval::Predictor>> = Vec::new();
            for m in &models {
                match m {
                    EvalModel::Cv => predictors.push(Box::new(touchdown::eval::Cv {
                        history: cv_history,
                    })),
                    EvalModel::Gmr => {
                        let path = gmr_model
                            .as_deref()
                            .context("--model gmr needs --gmr-model FILE")?;
                        predictors.push(Box::new(touchdown::gmr::model::GmrModel::load(path)?));
                    }
                    EvalModel::Gan | EvalModel::Process | EvalModel::Floor => {}
                }
            }
            let mut gan = match (models.contains(&EvalModel::Gan), gan_model.as_deref()) {
                (false, _) => None,
                (true, None) => bail!("--model gan needs --gan-model DIR"),
                (true, Some(dir)) => Some(touchdown::gan::Generator::open(dir, 1)?),
            };
            if samples == 0 {
                bail!("--samples must be >= 1");
            }
            // Opened once for all files: the discriminator beside the GAN's generator.
            let mut disc = gan_model
                .as_deref()
                .filter(|_| gan.is_some())
                .map(touchdown::gan::Discriminator::open)
                .transpose()?;
            for path in &data {
                // (sampler and sample count, per-step coverage) for each sampling model.
                let mut coverage: Vec<(String, Vec<f64>)> = Vec::new();
                let (n, mut evals) = touchdown::eval::evaluate_file(path, &predictors)?;
                let trajs = touchdown::data::read_windows(path)?;
                let mut counts = vec![samples];
                if spread_samples > 0 && spread_samples != samples {
                    counts.push(spread_samples);
                }
                let mut scores = None;
                if let Some(g) = gan.as_mut() {
                    for &k in &counts {
                        let ge = touchdown::eval::evaluate_gan(&trajs, g, k, seed, noise)?;
                        if k == samples {
                            // Table 2's comparison: the real future against continuations.
                            let mut sets: Vec<(String, Vec<_>)> = vec![
                                (
                                    "truth".into(),
                                    trajs.iter().map(|t| touchdown::eval::split(t).1).collect(),
                                ),
                                (format!("gan (mean of {k})"), ge.mean.clone()),
                                ("gan (1 sample)".into(), ge.single.clone()),
                            ];
                            for p in &predictors {
                                sets.push((
                                    p.name(),
                                    trajs
                                        .iter()
                                        .map(|t| p.predict(&touchdown::eval::split(t).0))
                                        .collect(),
                                ));
                            }
                            if let Some(d) = disc.as_mut() {
                                scores =
                                    Some(touchdown::eval::score_table(path, &trajs, &sets, d)?);
                            }
                            evals.extend(ge.columns);
                        }
                        coverage.push((format!("gan, {k} samples"), ge.coverage90));
                    }
                }
                // The simulated set's own process, for --model process and --model floor.
                let process_for = |what: &str| {
                    touchdown::process::Process::for_path(path, seed)
                        .map(|p| touchdown::process::Process { design: noise, ..p })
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
                        let pe = touchdown::eval::evaluate_process(&trajs, &p, k);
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
                    evals.push(touchdown::eval::evaluate_floor(&trajs, &p, floor_samples));
                }
                if paper {
                    evals.extend(
                        touchdown::eval::paper_columns(path)
                            .context("--paper: the path names none of vertical, linear, real")?,
                    );
                }
                match format {
                    touchdown::report::render::Format::Json => {
                        println!(
                            "{}",
                            serde_json::to_string_pretty(
                                &serde_json::json!({"data": path, "trajectories": n, "models": evals, "coverage90": coverage.iter().cloned().collect::<std::collections::BTreeMap<_, _>>()})
                            )?
                        )
                    }
                    touchdown::report::render::Format::Csv => {
                        println!("data,model,metric,mean,std,n");
                        for e in &evals {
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
                    touchdown::report::render::Format::Markdown => {
                        println!("{}", touchdown::eval::markdown(path, n, &evals));
                        if let Some(t) = touchdown::eval::paired_markdown(&evals, "gmr") {
                            println!("{t}");
                        }
                        // How far each model is from the best possible point prediction.
                        if let Some(t) = models
                            .contains(&EvalModel::Floor)
                            .then(|| format!("floor (median of {floor_samples})"))
                            .and_then(|f| touchdown::eval::paired_markdown(&evals, &f))
                        {
                            println!("{t}");
                        }
                        if let Some(t) = &scores {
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
                            for (m, c) in &coverage {
                                let c: Vec<String> = c.iter().map(|v| format!("{v:.2}")).collect();
                                println!("| {m} | {} |", c.join(" | "));
                            }
                            println!();
                        }
                    }
                }
            }
            Ok(())
        }
        Command::Bench {
            what:
                BenchCommand::Pipeline {
                    pipeline,
                    repeat,
                    out,
                    args,
                },
        } => {
            if repeat == 0 {
                bail!("--repeat must be >= 1");
            }
            let runs =
                touchdown::bench::bench_pipeline(&pipeline, &overrides(&args), &out, repeat)?;
            println!("| run | positions | seconds | positions/s |\n|---|---|---|---|");
            for (i, r) in runs.iter().enumerate() {
                println!(
                    "| {} | {} | {:.3} | {:.0} |",
                    i + 1,
                    r.positions,
                    r.seconds,
                    r.positions_per_sec
                );
            }
            let rates: Vec<f64> = runs.iter().map(|r| r.positions_per_sec).collect();
            println!(
                "\nmedian: {:.0} positions/s over {} runs",
                touchdown::bench::median(&rates),
                runs.len()
            );
            Ok(())
        }
        Command::Flights {
            what:
                FlightsCommand::Extract {
                    inputs,
                    flights,
                    output,
                },
        } => {
            let mut all = Vec::new();
            for input in &inputs {
                all.extend(touchdown::data::read_flights(input, &[])?.flights);
            }
            let mut picked = Vec::new();
            for id in &flights {
                match all.iter().find(|f| &f.id == id) {
                    Some(f) => picked.push(f.clone()),
                    None => bail!("no flight {id:?} in {inputs:?}"),
                }
            }
            touchdown::data::write_flights_parquet(&output, &picked)?;
            let rows: usize = picked.iter().map(|f| f.samples.len()).sum();
            println!(
                "wrote {} flights, {rows} rows to {}",
                picked.len(),
                output.display()
            );
            Ok(())
        }
        Command::Flights {
            what:
                FlightsCommand::Simulate {
                    kind,
                    count,
                    seed,
                    output,
                },
        } => {
            let trajs = touchdown::sources::simulate::windows(kind, count, seed);
            touchdown::data::write_windows(&output, &trajs)?;
            println!("{}: {} trajectories", output.display(), trajs.len());
            Ok(())
        }
        Command::Flights {
            what: FlightsCommand::List { input },
        } => {
            let f = touchdown::data::read_flights(&input, &[])?;
            println!("flight_id,rows,t_first,t_last");
            for fl in &f.flights {
                let (a, b) = (
                    fl.samples.first().map(|s| s.0),
                    fl.samples.last().map(|s| s.0),
                );
                println!(
                    "{},{},{:.3},{:.3}",
                    fl.id,
                    fl.samples.len(),
                    a.unwrap_or(f64::NAN),
                    b.unwrap_or(f64::NAN)
                );
            }
            if !f.dropped.is_empty() {
                eprintln!("dropped rows: {:?}", f.dropped);
            }
            Ok(())
        }
    }
}
