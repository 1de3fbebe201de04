//! Command-line interface: dispatch to the verb's own file (`touchdown run` is `run.rs`,
//! `touchdown eval` is `eval.rs`, …), each with its `execute`; the arguments are in `args.rs`.

mod args;
mod bench;
mod calibrate;
mod check;
mod conflicts;
mod eval;
mod fit;
mod flights;
mod mavsim;
mod recover;
mod report;
mod router;
mod run;
mod schemas;
mod watch;

use anyhow::Result;

pub use args::Cli;
use args::Command;

/// Runs the verb `cli` names.
pub fn execute(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run {
            pipeline,
            host,
            args,
            summary_json,
        } => run::execute(
            &pipeline,
            &args,
            None,
            host.as_deref(),
            summary_json.as_deref(),
        ),
        Command::Stage {
            id,
            pipeline,
            args,
            summary_json,
        } => run::execute(&pipeline, &args, Some(&id), None, summary_json.as_deref()),
        Command::Check { pipeline, args } => check::execute(&pipeline, &args),
        Command::Recover { dir } => recover::execute(&dir),
        Command::Schemas { dir, check } => schemas::execute(&dir, check),
        Command::Report {
            dir,
            format,
            plot,
            examples,
        } => report::execute(&dir, format, plot.as_deref(), examples),
        Command::Eval(args) => eval::execute(args),
        Command::Alerts(args) => calibrate::alerts(args),
        Command::Fit { what } => match what {
            args::FitCommand::Spread(a) => calibrate::spread(a),
            args::FitCommand::Surprise(a) => calibrate::surprise(a),
            gmr => fit::execute(gmr),
        },
        Command::Bench { what } => bench::execute(what),
        Command::Flights { what } => flights::execute(what),
        Command::Conflicts { what } => conflicts::execute(what),
        Command::Mavsim(args) => mavsim::execute(args),
        Command::Watch(args) => watch::execute(args),
        Command::Router { config, listen } => router::execute(&config, &listen),
    }
}
