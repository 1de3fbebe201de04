//! `touchdown flights`: flight-log utilities (extract, list) and simulated window files.

use anyhow::{Result, bail};

use super::args::FlightsCommand;

pub fn execute(what: FlightsCommand) -> Result<()> {
    match what {
        FlightsCommand::Extract {
            inputs,
            flights,
            output,
        } => {
            let mut all = Vec::new();
            for input in &inputs {
                all.extend(touchdown::formats::flight_log::read_flights(input, &[])?.flights);
            }
            let mut picked = Vec::new();
            for id in &flights {
                match all.iter().find(|f| &f.id == id) {
                    Some(f) => picked.push(f.clone()),
                    None => bail!("no flight {id:?} in {inputs:?}"),
                }
            }
            touchdown::formats::flight_log::write_flights_parquet(&output, &picked)?;
            let rows: usize = picked.iter().map(|f| f.samples.len()).sum();
            println!(
                "wrote {} flights, {rows} rows to {}",
                picked.len(),
                output.display()
            );
            Ok(())
        }
        FlightsCommand::Pair {
            inputs,
            exclude_flights,
            count,
            seed,
            pipeline,
            truth_dt,
            output,
        } => {
            let mut all = Vec::new();
            for input in &inputs {
                all.extend(touchdown::formats::flight_log::read_flights(input, &[])?.flights);
            }
            all.retain(|f| !exclude_flights.contains(&f.id));
            let cfg = super::conflicts::conflict_config(&pipeline)?;
            let spec = touchdown::analysis::encounter::PairSpec {
                count,
                seed,
                dthr: cfg.dthr,
                zthr: cfg.zthr,
                ..Default::default()
            };
            let (log, scenarios) = touchdown::analysis::encounter::pair(&all, &spec)?;
            // A fresh checkout has no out/ yet.
            if let Some(dir) = output.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)?;
            }
            touchdown::formats::flight_log::write_flights_parquet(&output, &log)?;
            let truth = touchdown::analysis::encounter::truth(&log, &cfg.volume(), truth_dt);
            let csv = super::conflicts::scenarios_path(&output);
            std::fs::write(
                &csv,
                touchdown::analysis::encounter::scenarios_csv(&scenarios, &truth),
            )?;
            let losses = scenarios.iter().filter(|s| s.planned_loss).count();
            println!(
                "wrote {} scenarios ({losses} planned losses, {} conflicts in the recorded tracks) to {} and {}",
                scenarios.len(),
                truth.len(),
                output.display(),
                csv.display()
            );
            Ok(())
        }
        FlightsCommand::Simulate {
            kind,
            count,
            seed,
            output,
        } => {
            let trajs = touchdown::predict::simulator::windows(kind, count, seed);
            touchdown::formats::window_file::write_windows(&output, &trajs)?;
            println!("{}: {} trajectories", output.display(), trajs.len());
            Ok(())
        }
        FlightsCommand::Perturb {
            input,
            flight,
            kind,
            at,
            heading,
            output,
        } => {
            let mut all = touchdown::formats::flight_log::read_flights(&input, &[])?.flights;
            let Some(f) = all.iter_mut().find(|f| f.id == flight) else {
                bail!("no flight {flight:?} in {}", input.display());
            };
            let t0 = f.samples.first().map(|s| s.0).unwrap_or(0.0);
            let p = touchdown::analysis::perturb::Perturbation {
                kind,
                at: t0 + at,
                heading: heading.to_radians(),
            };
            f.samples = p.apply(&f.samples);
            touchdown::formats::flight_log::write_flights_parquet(&output, &all)?;
            println!(
                "wrote {} flights to {}: {flight} perturbed ({}) from t = {:.3} s",
                all.len(),
                output.display(),
                kind.name(),
                t0 + at
            );
            Ok(())
        }
        FlightsCommand::List { input } => {
            let f = touchdown::formats::flight_log::read_flights(&input, &[])?;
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
