//! `touchdown fit spread`, `touchdown fit surprise` and `touchdown alerts`: a GAN's calibration
//! files and the alerts measurement, argument checks and output.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::args::{AlertsArgs, SpreadArgs, SurpriseArgs};
use touchdown::analysis::alerts::{AlertsConfig, fit_surprise, markdown, measure};
use touchdown::analysis::calibrate::{NamedSet, SetSpec, fit_spread, load_set};
use touchdown::formats::flight_log::{LoggedFlight, read_flights};
use touchdown::predict::gan::{Discriminator, Generator};
use touchdown::predict::spread;
use touchdown::predict::surprise_table::SurpriseFile;

pub fn spread(a: SpreadArgs) -> Result<()> {
    if !(a.target > 0.0 && a.target < 1.0) {
        bail!("--target must be in (0, 1)");
    }
    if a.fit_samples < 2 || a.check_samples.iter().any(|k| *k < 2) {
        bail!("--fit-samples and --check-samples must be >= 2");
    }
    let mut g = Generator::open(&a.gan_model, 1)?;
    let dt = g.dt;
    let spec = |data: Vec<PathBuf>, flights: Vec<String>| SetSpec {
        data,
        index: a.index.clone(),
        dt,
        max_gap: a.resample.max_gap,
        stride: a.stride,
        flights,
    };
    let fit_spec = spec(a.data.clone(), a.fit_flights.clone());
    let val_spec = spec(a.val_data.clone(), a.val_flights.clone());
    let fit = NamedSet {
        name: "fit flights".into(),
        windows: load_set(&fit_spec)?,
        spec: &fit_spec,
    };
    let val = NamedSet {
        name: "validation flights".into(),
        windows: load_set(&val_spec)?,
        spec: &val_spec,
    };
    let shared: Vec<&String> = fit
        .windows
        .iter()
        .map(|l| &l.flight)
        .filter(|f| val.windows.iter().any(|v| &v.flight == *f))
        .collect();
    if let Some(f) = shared.first() {
        bail!("flight {f} is in both the fit and the validation flights");
    }
    eprintln!(
        "fit: {} windows, validation: {} windows",
        fit.windows.len(),
        val.windows.len()
    );
    let file = fit_spread(
        &mut g,
        &fit,
        &[val],
        a.fit_samples,
        &a.check_samples,
        a.target,
        (a.noise.seed, a.noise.noise),
    )?;
    println!("{}", touchdown::analysis::calibrate::markdown(&file));
    if a.dry_run {
        return Ok(());
    }
    let path = a.gan_model.join(spread::FILE);
    std::fs::write(&path, serde_json::to_string_pretty(&file)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}

/// The named flights of these logs (all of them if none are named), every name found.
fn flights_of(data: &[PathBuf], names: &[String]) -> Result<Vec<LoggedFlight>> {
    let mut out = Vec::new();
    for p in data {
        out.extend(
            read_flights(p, &[])?
                .flights
                .into_iter()
                .filter(|f| names.is_empty() || names.contains(&f.id)),
        );
    }
    for n in names {
        if !out.iter().any(|f| &f.id == n) {
            bail!("flight {n:?} is not in {data:?}");
        }
    }
    if out.is_empty() {
        bail!("no flights in {data:?}");
    }
    Ok(out)
}

fn step_of(g: &Generator, dir: &Path) -> Result<f64> {
    g.dt.with_context(|| {
        format!(
            "{} has no fixed time step: surprise alerts run on live windows",
            dir.display()
        )
    })
}

pub fn surprise(a: SurpriseArgs) -> Result<()> {
    let mut g = Generator::open(&a.gan_model, 1)?;
    let mut d = Discriminator::open(&a.gan_model)?;
    let dt = step_of(&g, &a.gan_model)?;
    let flights = flights_of(&a.data, &a.flights)?;
    let data = a.data.iter().map(|p| p.display().to_string()).collect();
    let file = fit_surprise(
        &mut g,
        &mut d,
        &flights,
        data,
        touchdown::analysis::alerts::Draw {
            dt,
            max_gap: a.resample.max_gap,
            samples: a.samples,
            seed: a.noise.seed,
            design: a.noise.noise,
        },
        a.default_score,
    )?
    .context("too few windows to make references from")?;
    let q = |r: &touchdown::core::surprise::Reference, level: f64| {
        r.quantiles[((r.quantiles.len() - 1) as f64 * level).round() as usize]
    };
    println!(
        "{} windows of {} flights: energy ratio median {:.3}, 99th percentile {:.3}; discriminator median {:.3}, 1st percentile {:.3}",
        file.windows,
        flights.len(),
        q(&file.energy, 0.5),
        q(&file.energy, 0.99),
        q(&file.discriminator, 0.5),
        q(&file.discriminator, 0.01),
    );
    file.save(&a.gan_model)?;
    println!(
        "wrote {}",
        a.gan_model
            .join(touchdown::predict::surprise_table::FILE)
            .display()
    );
    Ok(())
}

pub fn alerts(a: AlertsArgs) -> Result<()> {
    if !(a.alpha > 0.0 && a.alpha < 1.0) {
        bail!("--alpha must be in (0, 1)");
    }
    let mut g = Generator::open(&a.gan_model, 1)?;
    let mut d = Discriminator::open(&a.gan_model)?;
    let dt = step_of(&g, &a.gan_model)?;
    let table = SurpriseFile::load(&a.gan_model)?;
    let fitted_on: Vec<&String> = a
        .flights
        .iter()
        .filter(|f| table.flights.contains(f))
        .collect();
    if let Some(f) = fitted_on.first() {
        bail!("flight {f} made the references: measure on other flights");
    }
    let flights = flights_of(&a.data, &a.flights)?;
    let cfg = AlertsConfig {
        draw: touchdown::analysis::alerts::Draw {
            dt,
            max_gap: a.resample.max_gap,
            samples: table.samples,
            seed: a.noise.seed,
            design: a.noise.noise,
        },
        alpha: a.alpha,
        per_flight: a.per_flight,
    };
    let rows = measure(&mut g, &mut d, &table, &flights, &a.kinds, &cfg)?;
    match a.format {
        touchdown::analysis::report::render::Format::Json => {
            println!("{}", serde_json::to_string_pretty(&rows)?)
        }
        _ => println!("{}", markdown(&rows, a.alpha, &a.gan_model)),
    }
    Ok(())
}
