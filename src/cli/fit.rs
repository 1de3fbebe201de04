//! `touchdown fit gmr`: argument checks, loading labelled sets, progress, the fit table.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use super::args::{ConventionArg, FitCommand, RegKindArg};
use touchdown::analysis::fit_gmr::{Components, TrainConfig, train};
use touchdown::analysis::labelled::{self, Labelled};
use touchdown::formats::FormatError;
use touchdown::formats::window_file::{DataKind, data_kind};
use touchdown::predict::gmr::fit::{FitConfig, RegKind};
use touchdown::predict::gmr::model::Convention;

pub fn execute(cmd: FitCommand) -> Result<()> {
    let FitCommand::Gmr {
        data,
        index,
        dt,
        resample: super::args::ResampleArgs { max_gap },
        stride,
        exclude_flights,
        components,
        convention,
        restarts,
        max_iter,
        reg_kind,
        reg,
        reg_isotropic,
        seed,
        val_fraction,
        frame,
        out,
        name,
    } = cmd
    else {
        bail!("touchdown fit: not a GMR fit");
    };
    for (flag, grid) in [("--reg", &reg), ("--reg-isotropic", &reg_isotropic)] {
        if grid.is_empty() || grid.iter().any(|r| !(r.is_finite() && *r >= 0.0)) {
            bail!("{flag} values must be finite and >= 0");
        }
    }
    let regs = match reg_kind {
        RegKindArg::PerDimension => vec![(RegKind::PerDimension, reg)],
        RegKindArg::Isotropic => vec![(RegKind::Isotropic, reg_isotropic)],
        RegKindArg::Both => vec![
            (RegKind::PerDimension, reg),
            (RegKind::Isotropic, reg_isotropic),
        ],
    };
    if !(0.0..1.0).contains(&val_fraction) || val_fraction == 0.0 {
        bail!("--val-fraction must be in (0, 1)");
    }
    let windows = match data_kind(&data) {
        Ok(kind) => kind == DataKind::Windows,
        Err(FormatError::Mixed) => bail!("--data mixes window files and flight logs"),
        Err(e) => return Err(e.into()),
    };
    let items: Vec<Labelled> = if windows {
        let mut v = Vec::new();
        for p in &data {
            v.extend(labelled::from_window_file(p, index.as_deref())?);
        }
        v
    } else {
        let Some(dt) = dt else {
            bail!("raw flight logs need --dt (the window stage's)")
        };
        let paths: Vec<&Path> = data.iter().map(PathBuf::as_path).collect();
        let all = labelled::from_flights(&paths, dt, max_gap, &exclude_flights)?;
        labelled::every_nth_of_each_flight(all, stride)
    };
    if items.is_empty() {
        bail!("no trajectories in {data:?}");
    }
    let (train_set, val_set, val_flights) = labelled::split_by_flight(items, val_fraction, seed);
    let flights = |s: &[Labelled]| {
        s.iter()
            .map(|l| &l.flight)
            .collect::<std::collections::BTreeSet<_>>()
            .len()
    };
    eprintln!(
        "{} training trajectories from {} flights, {} validation from {} flights",
        train_set.len(),
        flights(&train_set),
        val_set.len(),
        val_flights.len()
    );
    let comps = if components == "auto" {
        // Full covariances of 60 dimensions are regularised, so a component needs fewer than
        // 60 trajectories of its own; 32 is where a well-tuned mixture of the linear set lands.
        let max = (train_set.len() / 50).clamp(1, 32);
        Components::Auto(
            [1, 2, 4, 8, 12, 16, 24, 32]
                .into_iter()
                .filter(|k| *k <= max)
                .collect(),
        )
    } else {
        let ks: Vec<usize> = components
            .split(',')
            .map(|k| k.trim().parse::<usize>())
            .collect::<Result<_, _>>()
            .context("--components must be auto, a number or comma-separated numbers")?;
        match ks.as_slice() {
            [k] => Components::Fixed(*k),
            _ => Components::Auto(ks),
        }
    };
    let conventions = match convention {
        ConventionArg::Absolute => vec![Convention::Absolute],
        ConventionArg::Relative => vec![Convention::Relative],
        ConventionArg::Both => vec![Convention::Absolute, Convention::Relative],
    };
    let name = name.unwrap_or_else(|| {
        out.file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or("gmr".into())
    });
    let split = if windows {
        match &index {
            Some(_) => format!(
                "by source flight (windows_index.csv), {val_fraction} of flights held out, seed {seed}"
            ),
            None => {
                format!("by trajectory (each its own flight), {val_fraction} held out, seed {seed}")
            }
        }
    } else {
        format!(
            "by flight, {val_fraction} of flights held out, seed {seed}; excluded: {exclude_flights:?}"
        )
    };
    let cfg = TrainConfig {
        name: name.clone(),
        components: comps,
        conventions,
        fit: FitConfig {
            components: 0,
            restarts,
            max_iter,
            tol: 1e-6,
            // Each candidate sets its own.
            reg: 0.0,
            reg_kind: RegKind::PerDimension,
            seed,
        },
        regs,
        dt,
        frame,
        data: data.iter().map(|p| p.display().to_string()).collect(),
        split,
        val_flights,
    };
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}")
            .unwrap_or(ProgressStyle::default_spinner()),
    );
    let t = Instant::now();
    let (file, tried) = train(&train_set, &val_set, &cfg, &mut |label, r, it, ll| {
        bar.set_message(format!(
            "{label} restart {r} iteration {it} log-likelihood {ll:.4}"
        ));
        bar.tick();
    })?;
    bar.finish_and_clear();
    eprintln!(
        "| convention | components | reg | reg kind | val ADE | val log-lik | fit s |\n|---|---|---|---|---|---|---|"
    );
    for c in &tried {
        eprintln!(
            "| {:?} | {} | {:e} | {:?} | {:.4} | {:.2} | {:.1} |",
            c.convention,
            c.components,
            c.reg,
            c.reg_kind,
            c.val_ade,
            c.val_log_likelihood,
            c.seconds
        );
    }
    let path = out.join("gmr.json");
    file.save(&path)?;
    println!(
        "wrote {} ({:?}, {} components, val ADE {:.4}, CV {:.4}) in {:.1} s",
        path.display(),
        file.convention,
        file.components,
        file.val_ade.iter().sum::<f64>() / file.val_ade.len() as f64,
        file.val_ade_cv.iter().sum::<f64>() / file.val_ade_cv.len() as f64,
        t.elapsed().as_secs_f64()
    );
    Ok(())
}
