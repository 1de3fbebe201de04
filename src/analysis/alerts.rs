//! `touchdown fit surprise` and `touchdown alerts`: the surprise scores' references on normal
//! training flights, and how often each score alerts on held-out normal flights (false alarms)
//! and on the same flights perturbed ([`crate::analysis::perturb`]): the share of perturbations
//! alerted within 1 s, and the delay from the perturbation to the first alert.
//!
//! A window's alert can only come once its ten future points have arrived, at `t_last + 10·dt`
//! on the log's clock; the first alert after a perturbation usually comes from a window that
//! ended before it, whose future the perturbation bent.

use std::path::Path;

use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::analysis::labelled::timed_trajectories_of;
use crate::analysis::perturb::{Kind, Perturbation};
use crate::core::msg::{HORIZON, Point};
use crate::core::resample::secs_to_ns;
use crate::core::sampling::Design;
use crate::core::stats::{quantile, ratio_se};
use crate::core::surprise::{Reference, Tail, energy_ratio};
use crate::core::trajectory::{Trajectory, split};
use crate::formats::flight_log::LoggedFlight;
use crate::predict::gan::{Discriminator, Generator, window_noise};
use crate::predict::onnx::OnnxError;
use crate::predict::surprise_table::{FORMAT, ScoreKind, SurpriseFile};

/// Both scores of one window, and when its future was complete (seconds, the log's clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scored {
    pub complete_at: f64,
    pub energy: f64,
    pub discriminator: f64,
}

/// How windows are made and drawn: the window stage's grid, and the gan stage's samples.
#[derive(Debug, Clone, Copy)]
pub struct Draw {
    pub dt: f64,
    pub max_gap: f64,
    pub samples: usize,
    pub seed: u64,
    pub design: Design,
}

/// Scores every window of one flight's samples (`vehicle` seeds the noise, as the stage's
/// vehicle id does).
pub fn score_flight(
    g: &mut Generator,
    d: &mut Discriminator,
    vehicle: &str,
    samples: &[(f64, Point)],
    draw: Draw,
) -> Result<Vec<Scored>, OnnxError> {
    let Draw {
        dt,
        max_gap,
        samples: k,
        seed,
        design,
    } = draw;
    let f = LoggedFlight {
        id: vehicle.to_string(),
        samples: samples.to_vec(),
    };
    let windows: Vec<(i64, Trajectory)> = timed_trajectories_of(&f, dt, max_gap);
    let mut out = Vec::with_capacity(windows.len());
    for chunk in windows.chunks(128) {
        let obs: Vec<[Point; HORIZON]> = chunk.iter().map(|(_, t)| split(t).0).collect();
        let truth: Vec<[Point; HORIZON]> = chunk.iter().map(|(_, t)| split(t).1).collect();
        let mut z = Vec::new();
        for (t_last, _) in chunk {
            // The window's number on its track, as the stage's seq would be.
            let seq = (*t_last / secs_to_ns(dt)) as u64;
            z.extend(window_noise(seed, vehicle, seq, k, g.noise_dim, design));
        }
        let drawn = g.predict(&obs, &z, k)?;
        let disc = d.score(obs.iter().zip(truth.iter()))?;
        for (((t_last, _), s), (y, ds)) in chunk.iter().zip(&drawn).zip(truth.iter().zip(disc)) {
            out.push(Scored {
                complete_at: *t_last as f64 / 1e9 + HORIZON as f64 * dt,
                energy: energy_ratio(&s.samples, y).unwrap_or(f64::NAN),
                discriminator: ds,
            });
        }
    }
    Ok(out)
}

/// The references of both scores on these (normal, training) flights.
pub fn fit_surprise(
    g: &mut Generator,
    d: &mut Discriminator,
    flights: &[LoggedFlight],
    data: Vec<String>,
    draw: Draw,
    default_score: ScoreKind,
) -> Result<Option<SurpriseFile>, OnnxError> {
    let mut scored = Vec::new();
    for f in flights {
        scored.extend(score_flight(g, d, &f.id, &f.samples, draw)?);
    }
    let energy: Vec<f64> = scored.iter().map(|s| s.energy).collect();
    let disc: Vec<f64> = scored.iter().map(|s| s.discriminator).collect();
    let (Some(energy), Some(discriminator)) = (
        Reference::fit(&energy, Tail::High),
        Reference::fit(&disc, Tail::Low),
    ) else {
        return Ok(None);
    };
    Ok(Some(SurpriseFile {
        format: FORMAT.into(),
        samples: draw.samples,
        dt: draw.dt,
        default_score,
        energy,
        discriminator,
        data,
        flights: flights.iter().map(|f| f.id.clone()).collect(),
        windows: scored.len(),
    }))
}

/// One row of the alerts table: one perturbation kind, one score.
#[derive(Debug, Clone, Serialize)]
pub struct AlertRow {
    pub kind: Kind,
    /// `false_alarms` (every window of the flights as logged) or `perturbations` (the seeded
    /// instants; kind `none` there is the chance of an alert in that second anyway).
    pub measure: &'static str,
    pub score: &'static str,
    pub flights: usize,
    /// Normal flights: every window. Perturbed: the perturbations.
    pub cases: usize,
    /// Normal flights: windows alerted. Perturbed: perturbations alerted within 1 s.
    pub alerted: usize,
    pub rate: f64,
    /// Standard error of `rate` over flights.
    pub se: f64,
    /// Perturbed: alerted within 3 s; the median and 90th percentile delay of the first alert.
    pub within_3s: usize,
    pub delay_median: Option<f64>,
    pub delay_p90: Option<f64>,
}

/// Options of an alerts measurement.
#[derive(Debug, Clone)]
pub struct AlertsConfig {
    pub draw: Draw,
    pub alpha: f64,
    /// Perturbations per flight and kind.
    pub per_flight: usize,
}

/// Clustered standard error of a rate whose cases (`.0`, of which `.1` hit) are grouped by flight.
fn clustered_se(groups: &[(usize, usize)]) -> f64 {
    let g: Vec<(f64, f64)> = groups.iter().map(|&(n, h)| (n as f64, h as f64)).collect();
    ratio_se(&g)
}

/// False alarms on `flights` as logged, and detection of each kind of `kinds` placed at
/// `per_flight` seeded times in each flight (between 2 s after its start and 4 s before its
/// end; `none` at the same times gives the chance of an alert in that second anyway).
pub fn measure(
    g: &mut Generator,
    d: &mut Discriminator,
    table: &SurpriseFile,
    flights: &[LoggedFlight],
    kinds: &[Kind],
    cfg: &AlertsConfig,
) -> Result<Vec<AlertRow>, OnnxError> {
    let scores = [ScoreKind::Energy, ScoreKind::Discriminator];
    let p = |s: &Scored, kind: ScoreKind| match kind {
        ScoreKind::Energy => table.energy.p_value(s.energy),
        ScoreKind::Discriminator => table.discriminator.p_value(s.discriminator),
    };
    let mut rows = Vec::new();
    // False alarms: every window of every flight as logged.
    let mut normal: Vec<Vec<Scored>> = Vec::new();
    for f in flights {
        normal.push(score_flight(g, d, &f.id, &f.samples, cfg.draw)?);
    }
    for &score in &scores {
        let groups: Vec<(usize, usize)> = normal
            .iter()
            .map(|w| {
                (
                    w.len(),
                    w.iter().filter(|s| p(s, score) < cfg.alpha).count(),
                )
            })
            .collect();
        let (n, hits) = groups.iter().fold((0, 0), |a, g| (a.0 + g.0, a.1 + g.1));
        rows.push(AlertRow {
            kind: Kind::None,
            measure: "false_alarms",
            score: score.name(),
            flights: flights.len(),
            cases: n,
            alerted: hits,
            rate: hits as f64 / n.max(1) as f64,
            se: clustered_se(&groups),
            within_3s: 0,
            delay_median: None,
            delay_p90: None,
        });
    }
    // Perturbations: per kind, per flight, per seeded time; windows near it only.
    for &kind in kinds {
        // Per score: per flight (cases, alerted within 1 s), and every delay seen within 3 s.
        let mut groups: Vec<Vec<(usize, usize)>> = vec![Vec::new(); scores.len()];
        let mut delays: Vec<Vec<f64>> = vec![Vec::new(); scores.len()];
        let mut cases = 0;
        for (fi, f) in flights.iter().enumerate() {
            let (Some(t0), Some(t1)) = (f.samples.first(), f.samples.last()) else {
                continue;
            };
            let (t0, t1) = (t0.0 + 2.0, t1.0 - 4.0);
            if t1 <= t0 {
                continue;
            }
            // The same instants for every kind: seeded by flight only.
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
                cfg.draw.seed ^ (fi as u64).wrapping_mul(0x9e37),
            );
            let mut hits = vec![0usize; scores.len()];
            for _ in 0..cfg.per_flight {
                let at = rng.random_range(t0..t1);
                let heading = rng.random_range(0.0..std::f64::consts::TAU);
                let pert = Perturbation { kind, at, heading };
                let near: Vec<(f64, Point)> = pert
                    .apply(&f.samples)
                    .into_iter()
                    .filter(|(t, _)| *t >= at - 2.5 && *t <= at + 4.5)
                    .collect();
                let scored = score_flight(g, d, &f.id, &near, cfg.draw)?;
                cases += 1;
                for (si, &score) in scores.iter().enumerate() {
                    let first = scored
                        .iter()
                        .filter(|s| s.complete_at > at && p(s, score) < cfg.alpha)
                        .map(|s| s.complete_at - at)
                        .fold(f64::INFINITY, f64::min);
                    if first <= 1.0 {
                        hits[si] += 1;
                    }
                    if first <= 3.0 {
                        delays[si].push(first);
                    }
                }
            }
            for si in 0..scores.len() {
                groups[si].push((cfg.per_flight, hits[si]));
            }
        }
        for (si, &score) in scores.iter().enumerate() {
            let alerted: usize = groups[si].iter().map(|g| g.1).sum();
            rows.push(AlertRow {
                kind,
                measure: "perturbations",
                score: score.name(),
                flights: groups[si].len(),
                cases,
                alerted,
                rate: alerted as f64 / cases.max(1) as f64,
                se: clustered_se(&groups[si]),
                within_3s: delays[si].len(),
                delay_median: quantile(&mut delays[si].clone(), 0.5),
                delay_p90: quantile(&mut delays[si], 0.9),
            });
        }
    }
    Ok(rows)
}

/// The alerts table in markdown.
pub fn markdown(rows: &[AlertRow], alpha: f64, path: &Path) -> String {
    let mut s = format!(
        "# touchdown alerts: {} at p < {alpha}\n\n| perturbation | score | flights | cases | alerted | rate ± se | within 3 s | delay median | delay p90 |\n|---|---|---|---|---|---|---|---|---|\n",
        path.display()
    );
    let opt = |v: Option<f64>| v.map(|d| format!("{d:.2} s")).unwrap_or("–".into());
    for r in rows {
        let what = match (r.measure, r.kind) {
            ("false_alarms", _) => "none: false alarms per window".to_string(),
            (_, Kind::None) => "none at the same instants: alerted within 1 s by chance".into(),
            (_, k) => format!("{}: alerted within 1 s", k.name()),
        };
        s.push_str(&format!(
            "| {what} | {} | {} | {} | {} | {:.2}% ± {:.2}% | {} | {} | {} |\n",
            r.score,
            r.flights,
            r.cases,
            r.alerted,
            100.0 * r.rate,
            100.0 * r.se,
            if r.measure == "false_alarms" {
                "–".to_string()
            } else {
                r.within_3s.to_string()
            },
            opt(r.delay_median),
            opt(r.delay_p90),
        ));
    }
    s
}
