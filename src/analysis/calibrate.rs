//! `touchdown fit spread`: a GAN's per-step spread gains fitted on some flights, and the 90%
//! region's coverage before and after on those and on held-out flights, with standard errors
//! over flights ([`crate::predict::spread`]).

use std::path::{Path, PathBuf};

use crate::analysis::labelled::{self, Labelled};
use crate::core::msg::{HORIZON, Point};
use crate::core::sampling::Design;
use crate::core::trajectory::{Samples, split};
use crate::formats::FormatError;
use crate::formats::window_file::{DataKind, data_kind};
use crate::predict::gan::{Generator, window_noise_into};
use crate::predict::onnx::OnnxError;
use crate::predict::spread::{self, Check, Coverage, Spread, SpreadFile};

/// Which windows: window files (with `index` for their flights) or raw flight logs resampled
/// at `dt` as the window stage does; every `stride`-th of a flight; only `flights` (all if
/// empty).
#[derive(Debug, Clone)]
pub struct SetSpec {
    pub data: Vec<PathBuf>,
    pub index: Option<PathBuf>,
    pub dt: Option<f64>,
    pub max_gap: f64,
    pub stride: usize,
    pub flights: Vec<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error(transparent)]
    Format(#[from] FormatError),
    #[error(transparent)]
    Onnx(#[from] OnnxError),
    #[error("{0}")]
    Set(String),
}

/// The labelled windows a spec names.
pub fn load_set(spec: &SetSpec) -> Result<Vec<Labelled>, CalibrateError> {
    let windows = match data_kind(&spec.data) {
        Ok(kind) => kind == DataKind::Windows,
        Err(FormatError::Mixed) => {
            return Err(CalibrateError::Set(format!(
                "{:?} mixes window files and flight logs",
                spec.data
            )));
        }
        Err(e) => return Err(e.into()),
    };
    let mut items = Vec::new();
    if windows {
        for p in &spec.data {
            items.extend(labelled::from_window_file(p, spec.index.as_deref())?);
        }
    } else {
        let dt = spec.dt.ok_or_else(|| {
            CalibrateError::Set("raw flight logs need a dt (the window stage's)".into())
        })?;
        let paths: Vec<&Path> = spec.data.iter().map(PathBuf::as_path).collect();
        items = labelled::from_flights(&paths, dt, spec.max_gap, &[])?;
    }
    items.retain(|l| spec.flights.is_empty() || spec.flights.contains(&l.flight));
    for f in &spec.flights {
        if !items.iter().any(|l| &l.flight == f) {
            return Err(CalibrateError::Set(format!(
                "flight {f:?} has no windows in {:?}",
                spec.data
            )));
        }
    }
    let items = labelled::every_nth_of_each_flight(items, spec.stride);
    if items.is_empty() {
        return Err(CalibrateError::Set(format!(
            "no windows in {:?}",
            spec.data
        )));
    }
    Ok(items)
}

/// `k` samples for each window, noise seeded by (seed, flight, its number in the set), drawn
/// as the stage draws it; with the generator's spread gains as they are set.
pub fn draw(
    g: &mut Generator,
    set: &[Labelled],
    k: usize,
    seed: u64,
    design: Design,
) -> Result<Vec<Samples>, OnnxError> {
    let d = g.noise_dim;
    let mut out = Vec::with_capacity(set.len());
    for (c, chunk) in set.chunks(256).enumerate() {
        let obs: Vec<[Point; HORIZON]> = chunk.iter().map(|l| split(&l.traj).0).collect();
        let mut z = Vec::with_capacity(obs.len() * k * d);
        for (i, l) in chunk.iter().enumerate() {
            window_noise_into(&mut z, seed, &l.flight, (c * 256 + i) as u64, k, d, design);
        }
        out.extend(g.predict(&obs, &z, k)?);
    }
    Ok(out)
}

/// Each window's per-step ratios (truth's distance to the mean over the samples' 90th
/// percentile distance), with the generator's gains as they are set.
pub fn ratios_of(
    g: &mut Generator,
    set: &[Labelled],
    k: usize,
    seed: u64,
    design: Design,
) -> Result<Vec<[f64; HORIZON]>, OnnxError> {
    Ok(draw(g, set, k, seed, design)?
        .iter()
        .zip(set)
        .map(|(s, l)| spread::ratios(s, &split(&l.traj).1))
        .collect())
}

fn coverage_of(
    g: &mut Generator,
    set: &[Labelled],
    k: usize,
    seed: u64,
    design: Design,
) -> Result<Coverage, OnnxError> {
    let r = ratios_of(g, set, k, seed, design)?;
    let ids: Vec<&str> = set.iter().map(|l| l.flight.as_str()).collect();
    Ok(spread::coverage(&ids, &r, k))
}

fn flight_ids(set: &[Labelled]) -> Vec<String> {
    set.iter()
        .map(|l| l.flight.clone())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect()
}

/// One named set of windows to check coverage on.
pub struct NamedSet<'a> {
    pub name: String,
    pub spec: &'a SetSpec,
    pub windows: Vec<Labelled>,
}

/// Fits the gains on `fit` at `fit_samples` per window (with the generator's gains set to 1),
/// then checks coverage before and after at each of `check_samples` on every set.
pub fn fit_spread(
    g: &mut Generator,
    fit: &NamedSet,
    checks: &[NamedSet],
    fit_samples: usize,
    check_samples: &[usize],
    target: f64,
    (seed, design): (u64, Design),
) -> Result<SpreadFile, OnnxError> {
    g.spread = Spread::IDENTITY;
    let r = ratios_of(g, &fit.windows, fit_samples, seed, design)?;
    let gains = spread::fit_gains(&r, target);
    let fitted = Spread { gains };
    let mut out = Vec::new();
    for set in std::iter::once(fit).chain(checks) {
        let mut before = Vec::new();
        let mut after = Vec::new();
        for &k in check_samples {
            g.spread = Spread::IDENTITY;
            before.push(coverage_of(g, &set.windows, k, seed, design)?);
            g.spread = fitted.clone();
            after.push(coverage_of(g, &set.windows, k, seed, design)?);
        }
        out.push(Check {
            set: set.name.clone(),
            data: set
                .spec
                .data
                .iter()
                .map(|p| p.display().to_string())
                .collect(),
            flight_ids: flight_ids(&set.windows),
            before,
            after,
        });
    }
    out.insert(
        1,
        cross_validated(g, fit, fit_samples, check_samples, target, seed, design)?,
    );
    Ok(SpreadFile {
        format: spread::FORMAT.into(),
        gains: gains.to_vec(),
        fitted_samples: fit_samples,
        target,
        seed,
        checks: out,
    })
}

/// Coverage on the fit flights, each flight's windows judged with gains fitted on the other
/// flights only: an honest figure where every flight held out is needed for the fit. A gain
/// scales every sample's distance to the mean, so a window's ratio after gain g is its ratio
/// before over g, and nothing is drawn twice.
fn cross_validated(
    g: &mut Generator,
    fit: &NamedSet,
    fit_samples: usize,
    check_samples: &[usize],
    target: f64,
    seed: u64,
    design: Design,
) -> Result<Check, OnnxError> {
    g.spread = Spread::IDENTITY;
    let ids: Vec<&str> = fit.windows.iter().map(|l| l.flight.as_str()).collect();
    let at_fit = ratios_of(g, &fit.windows, fit_samples, seed, design)?;
    let flights = flight_ids(&fit.windows);
    let mut before = Vec::new();
    let mut after = Vec::new();
    for &k in check_samples {
        let r = if k == fit_samples {
            at_fit.clone()
        } else {
            ratios_of(g, &fit.windows, k, seed, design)?
        };
        let mut judged = r.clone();
        for f in &flights {
            let others: Vec<[f64; HORIZON]> = at_fit
                .iter()
                .zip(&ids)
                .filter(|(_, id)| **id != f.as_str())
                .map(|(r, _)| *r)
                .collect();
            let gains = spread::fit_gains(&others, target);
            for (j, id) in judged.iter_mut().zip(&ids) {
                if *id == f.as_str() {
                    for (v, g) in j.iter_mut().zip(gains) {
                        *v /= g;
                    }
                }
            }
        }
        before.push(spread::coverage(&ids, &r, k));
        after.push(spread::coverage(&ids, &judged, k));
    }
    Ok(Check {
        set: "fit flights, cross-validated (each flight by gains fitted on the others)".into(),
        data: fit
            .spec
            .data
            .iter()
            .map(|p| p.display().to_string())
            .collect(),
        flight_ids: flights,
        before,
        after,
    })
}

/// The before/after table of a spread file, per set and sample count.
pub fn markdown(f: &SpreadFile) -> String {
    let mut s = String::new();
    let row = |label: &str, c: &Coverage| {
        let cells: Vec<String> = c
            .per_step
            .iter()
            .zip(&c.se)
            .map(|(p, e)| format!("{p:.2}±{e:.2}"))
            .collect();
        format!("| {label} | {} |\n", cells.join(" | "))
    };
    s.push_str(&format!(
        "Gains per step: {}\n\n",
        f.gains
            .iter()
            .map(|g| format!("{g:.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    let head: Vec<String> = (1..=HORIZON).map(|k| k.to_string()).collect();
    for c in &f.checks {
        let (w, fl) = c
            .before
            .first()
            .map(|b| (b.windows, b.flights))
            .unwrap_or_default();
        s.push_str(&format!(
            "{} ({w} windows, {fl} flights): coverage of the 90% region per step, ± standard error over flights\n\n| | {} |\n|---|{}\n",
            c.set,
            head.join(" | "),
            "---|".repeat(HORIZON)
        ));
        for (b, a) in c.before.iter().zip(&c.after) {
            s.push_str(&row(&format!("before, K = {}", b.samples), b));
            s.push_str(&row(&format!("after, K = {}", a.samples), a));
        }
        s.push('\n');
    }
    s
}
