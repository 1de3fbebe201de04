//! `touchdown eval`: per-point displacement error of models on the paper's window files.
//!
//! For each trajectory (steps 0..9 observed, 10..19 the truth), a model predicts 10 points
//! from the observed 10; each table cell is mean ± sample std over trajectories of the error of
//! point k, as in the paper's Table 1.

use std::path::Path;

use crate::analysis::report::render::Table;
use crate::core::msg::{HORIZON, Point};
use crate::core::stats::{MeanStd, dist};
use crate::core::trajectory::split;
use crate::core::trajectory::{Samples, Trajectory, median_of};
use crate::formats::FormatError;
use crate::formats::window_file::read_windows;
use crate::predict::Predictor;

/// Errors of one model on one file.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ModelEval {
    pub model: String,
    pub per_point: Vec<MeanStd>,
    pub ade: MeanStd,
    pub fde: MeanStd,
    /// Per trajectory, per point: the errors the summaries come from (for paired comparisons).
    #[serde(skip)]
    pub errors: Vec<[f64; HORIZON]>,
}

pub fn evaluate(trajs: &[Trajectory], model: &dyn Predictor) -> ModelEval {
    let preds: Vec<[Point; HORIZON]> = trajs.iter().map(|t| model.predict(&split(t).0)).collect();
    columns(&model.name(), trajs, &preds)
}

/// Evaluates every model on the file at `path`.
pub fn evaluate_file(
    path: &Path,
    models: &[Box<dyn Predictor>],
) -> Result<(usize, Vec<ModelEval>), FormatError> {
    let trajs = read_windows(path)?;
    Ok((
        trajs.len(),
        models
            .iter()
            .map(|m| evaluate(&trajs, m.as_ref()))
            .collect(),
    ))
}

/// The markdown table of an evaluation.
pub fn markdown(path: &Path, n: usize, evals: &[ModelEval]) -> String {
    let t = Table {
        columns: evals
            .iter()
            .map(|e| (e.model.clone(), e.per_point.as_slice()))
            .collect(),
        extra: vec![
            ("ADE", evals.iter().map(|e| e.ade).collect()),
            ("FDE", evals.iter().map(|e| e.fde).collect()),
        ],
    };
    format!(
        "# touchdown eval: {} ({n} trajectories)\n\nPer-point displacement error, mean ± sample std:\n\n{}",
        path.display(),
        t.markdown(2)
    )
}

/// The paper's Table 1 (Xiang et al. 2023), per point: (GAN mean, std, GMR mean, std), on its
/// 100 evaluation trajectories per dataset (a split not in ../shared/data).
/// One row of the paper's Table 1: GAN mean, GAN std, GMR mean, GMR std.
pub type PaperRow = (f64, f64, f64, f64);

pub const PAPER_TABLE1: [(&str, [PaperRow; HORIZON]); 3] = [
    (
        "vertical",
        [
            (7.13, 2.13, 8.61, 3.53),
            (9.11, 4.2, 11.12, 4.87),
            (10.83, 4.96, 12.49, 5.52),
            (12.11, 5.56, 14.04, 5.73),
            (12.99, 5.92, 14.3, 5.81),
            (13.44, 6.32, 14.19, 5.67),
            (14.79, 6.76, 13.99, 5.69),
            (15.06, 7.09, 12.52, 5.81),
            (15.02, 6.97, 10.92, 4.07),
            (14.88, 8.41, 9.0, 3.69),
        ],
    ),
    (
        "linear",
        [
            (5.01, 2.25, 6.17, 2.51),
            (7.31, 3.44, 9.1, 3.86),
            (8.93, 4.55, 10.05, 4.5),
            (10.4, 5.33, 11.28, 5.19),
            (11.88, 6.12, 11.72, 5.25),
            (12.67, 6.4, 12.57, 6.13),
            (14.07, 6.51, 12.45, 5.69),
            (14.97, 7.68, 12.27, 5.41),
            (16.04, 8.53, 11.46, 5.62),
            (17.01, 8.97, 10.93, 5.72),
        ],
    ),
    (
        "real",
        [
            (0.10, 0.05, 0.15, 0.06),
            (0.11, 0.04, 0.18, 0.07),
            (0.11, 0.03, 0.22, 0.09),
            (0.12, 0.03, 0.23, 0.12),
            (0.13, 0.04, 0.23, 0.09),
            (0.14, 0.04, 0.23, 0.11),
            (0.15, 0.05, 0.23, 0.1),
            (0.14, 0.06, 0.24, 0.1),
            (0.14, 0.07, 0.21, 0.16),
            (0.18, 0.08, 0.24, 0.21),
        ],
    ),
];

/// A score's (mean, std).
type ScoreStat = (f64, f64);

/// The paper's Table 2: discriminator scores of true and generated trajectories.
pub const PAPER_TABLE2: [(&str, ScoreStat, ScoreStat); 3] = [
    ("vertical", (2.79, 0.31), (-9.7, 0.43)),
    ("linear", (2.99, 0.77), (-7.93, 0.67)),
    ("real", (2.32, 2.76), (0.21, 0.86)),
];

/// The discriminator's scores of observed + continuation for each labelled set of
/// continuations (one per trajectory), as markdown, with the paper's Table 2 row for the
/// dataset `path` names.
pub fn score_table(
    path: &Path,
    trajs: &[Trajectory],
    sets: &[(String, Vec<[Point; HORIZON]>)],
    d: &mut crate::predict::gan::Discriminator,
) -> Result<String, crate::predict::onnx::OnnxError> {
    let obs: Vec<[Point; HORIZON]> = trajs.iter().map(|t| split(t).0).collect();
    let mut out = String::from(
        "Discriminator score of observed + continuation (a logit, real high), mean ± sample std:\n\n| scored | n | score |\n|---|---|---|\n",
    );
    for (name, cont) in sets {
        let s = d.score(obs.iter().zip(cont.iter()))?;
        let m = MeanStd::of(&s);
        out.push_str(&format!(
            "| {name} | {} | {:.2}±{:.2} |\n",
            m.n, m.mean, m.std
        ));
    }
    let p = path.to_string_lossy();
    if let Some((name, t, f)) = PAPER_TABLE2.iter().find(|(n, _, _)| p.contains(n)) {
        out.push_str(&format!(
            "| paper Table 2, {name}: true | 100 | {:.2}±{:.2} |\n| paper Table 2, {name}: fake | 100 | {:.2}±{:.2} |\n",
            t.0, t.1, f.0, f.1
        ));
    }
    Ok(out)
}

/// The paper's GAN and GMR columns for the dataset a path names (vertical, linear or real).
pub fn paper_columns(path: &Path) -> Option<Vec<ModelEval>> {
    let p = path.to_string_lossy();
    let (_, rows) = PAPER_TABLE1.iter().find(|(name, _)| p.contains(name))?;
    let col = |name: &str, f: &dyn Fn(&PaperRow) -> (f64, f64)| {
        let per_point: Vec<MeanStd> = rows
            .iter()
            .map(f)
            .map(|(mean, std)| MeanStd { mean, std, n: 100 })
            .collect();
        let mean = per_point.iter().map(|m| m.mean).sum::<f64>() / HORIZON as f64;
        ModelEval {
            model: name.to_string(),
            fde: per_point[HORIZON - 1],
            ade: MeanStd {
                mean,
                std: f64::NAN,
                n: 100,
            },
            per_point,
            // Published summaries only.
            errors: Vec::new(),
        }
    };
    Some(vec![
        col("paper GAN", &|r| (r.0, r.1)),
        col("paper GMR", &|r| (r.2, r.3)),
    ])
}

/// Per-point errors of one model from per-trajectory point predictions.
fn columns(name: &str, trajs: &[Trajectory], preds: &[[Point; HORIZON]]) -> ModelEval {
    let mut errors: Vec<Vec<f64>> = (0..HORIZON)
        .map(|_| Vec::with_capacity(trajs.len()))
        .collect();
    let mut ade = Vec::with_capacity(trajs.len());
    let mut per_traj = Vec::with_capacity(trajs.len());
    for (t, p) in trajs.iter().zip(preds) {
        let (_, fut) = split(t);
        let e: [f64; HORIZON] = std::array::from_fn(|k| dist(&p[k], &fut[k]));
        ade.push(e.iter().sum::<f64>() / HORIZON as f64);
        for (k, v) in e.iter().enumerate() {
            errors[k].push(*v);
        }
        per_traj.push(e);
    }
    let per_point: Vec<MeanStd> = errors.iter().map(|e| MeanStd::of(e)).collect();
    ModelEval {
        model: name.to_string(),
        fde: per_point[HORIZON - 1],
        per_point,
        ade: MeanStd::of(&ade),
        errors: per_traj,
    }
}

/// Every column's per-point error minus `base`'s on the same trajectories, as mean ± standard
/// error of the mean: a difference within about two standard errors of zero is not resolved by
/// this many trajectories. None without a `base` column or without another to compare.
pub fn paired_markdown(evals: &[ModelEval], base: &str) -> Option<String> {
    let b = evals.iter().find(|e| e.model == base)?;
    let others: Vec<&ModelEval> = evals
        .iter()
        .filter(|e| e.model != base && e.errors.len() == b.errors.len())
        .collect();
    if others.is_empty() {
        return None;
    }
    let mut out = format!(
        "Per-point error minus {base}'s on the same trajectories, mean ± standard error (negative: better than {base}):\n\n| point |"
    );
    for e in &others {
        out += &format!(" {} |", e.model);
    }
    out += &format!("\n|---|{}\n", "---|".repeat(others.len()));
    for k in 0..=HORIZON {
        out += &if k < HORIZON {
            format!("| {} |", k + 1)
        } else {
            "| ADE |".to_string()
        };
        for e in &others {
            let d: Vec<f64> = e
                .errors
                .iter()
                .zip(&b.errors)
                .map(|(x, y)| {
                    if k < HORIZON {
                        x[k] - y[k]
                    } else {
                        (x.iter().sum::<f64>() - y.iter().sum::<f64>()) / HORIZON as f64
                    }
                })
                .collect();
            let m = MeanStd::of(&d);
            out += &format!(" {:+.3}±{:.3} |", m.mean, m.std / (m.n as f64).sqrt());
        }
        out.push('\n');
    }
    Some(out)
}

/// The GAN's errors and the honesty of its spread.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GanEval {
    pub columns: Vec<ModelEval>,
    /// Per trajectory: the mean of the samples, and the first sample.
    #[serde(skip)]
    pub mean: Vec<[Point; HORIZON]>,
    #[serde(skip)]
    pub single: Vec<[Point; HORIZON]>,
    /// Per step: the share of trajectories whose true point is closer to the samples' mean than
    /// the 90th percentile of the samples' own distances to it (0.9 for a calibrated spread).
    pub coverage90: Vec<f64>,
}

/// The 90th percentile (nearest rank) of `v`.
fn p90(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let i = ((0.9 * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    v[i]
}

/// A sampler on window files, three ways: the mean of `k` samples (our point prediction), one
/// sample (the paper's protocol), and the best of `k` by ADE (Social-GAN's minADE@k); and the
/// coverage of its samples. `draw(first, obs)` returns `k` samples for each window of `obs`,
/// whose first is window number `first` of the file.
pub fn evaluate_samples<E>(
    name: &str,
    trajs: &[Trajectory],
    k: usize,
    mut draw: impl FnMut(usize, &[[Point; HORIZON]]) -> Result<Vec<Samples>, E>,
) -> Result<GanEval, E> {
    let mut covered = [0usize; HORIZON];
    let mut mean = Vec::with_capacity(trajs.len());
    let mut median = Vec::with_capacity(trajs.len());
    let mut single = Vec::with_capacity(trajs.len());
    let mut best = Vec::with_capacity(trajs.len());
    for (c, chunk) in trajs.chunks(256).enumerate() {
        let obs: Vec<[Point; HORIZON]> = chunk.iter().map(|t| split(t).0).collect();
        for (t, s) in chunk.iter().zip(draw(c * 256, &obs)?) {
            let (_, fut) = split(t);
            let ade =
                |p: &[Point; HORIZON]| (0..HORIZON).map(|j| dist(&p[j], &fut[j])).sum::<f64>();
            let b = s
                .samples
                .iter()
                .min_by(|a, b| ade(a).total_cmp(&ade(b)))
                .copied()
                .unwrap_or(s.mean);
            for (j, c) in covered.iter_mut().enumerate() {
                let mut d: Vec<f64> = s.samples.iter().map(|x| dist(&x[j], &s.mean[j])).collect();
                if dist(&fut[j], &s.mean[j]) < p90(&mut d) {
                    *c += 1;
                }
            }
            mean.push(s.mean);
            median.push(median_of(&s.samples));
            single.push(s.samples.first().copied().unwrap_or(s.mean));
            best.push(b);
        }
    }
    Ok(GanEval {
        columns: vec![
            columns(&format!("{name} (mean of {k})"), trajs, &mean),
            columns(&format!("{name} (median of {k})"), trajs, &median),
            columns(&format!("{name} (1 sample)"), trajs, &single),
            columns(&format!("{name} minADE@{k}"), trajs, &best),
        ],
        mean,
        single,
        coverage90: covered
            .iter()
            .map(|c| *c as f64 / trajs.len().max(1) as f64)
            .collect(),
    })
}

/// The GAN on window files (see [`evaluate_samples`]); noise seeded per window number.
pub fn evaluate_gan(
    trajs: &[Trajectory],
    g: &mut crate::predict::gan::Generator,
    k: usize,
    seed: u64,
    design: crate::core::sampling::Design,
) -> Result<GanEval, crate::predict::onnx::OnnxError> {
    let d = g.noise_dim;
    evaluate_samples("gan", trajs, k, |first, obs| {
        let mut z: Vec<f32> = Vec::with_capacity(obs.len() * k * d);
        for i in 0..obs.len() {
            crate::predict::gan::window_noise_into(
                &mut z,
                seed,
                "eval",
                (first + i) as u64,
                k,
                d,
                design,
            );
        }
        g.predict(obs, &z, k)
    })
}

/// The simulated sets' generating process (see [`crate::predict::process`]): its mean of many samples is
/// the floor, and its coverage the calibrated reference.
pub fn evaluate_process(
    trajs: &[Trajectory],
    p: &crate::predict::process::Process,
    k: usize,
) -> GanEval {
    let r: Result<GanEval, std::convert::Infallible> =
        evaluate_samples("process", trajs, k, |first, obs| {
            Ok(obs
                .iter()
                .enumerate()
                .map(|(i, o)| p.sample((first + i) as u64, o, k))
                .collect())
        });
    match r {
        Ok(e) => e,
        Err(never) => match never {},
    }
}

/// The floor on a simulated set: per trajectory, the geometric median of `k` rollouts of its
/// generating process, the best point prediction under per-point
/// displacement error. Its errors on a finite set are themselves a draw, so another model can
/// beat it at a point by chance; the paired table shows by how much.
pub fn evaluate_floor(
    trajs: &[Trajectory],
    p: &crate::predict::process::Process,
    k: usize,
) -> ModelEval {
    let preds: Vec<[Point; HORIZON]> = trajs
        .iter()
        .enumerate()
        .map(|(i, t)| median_of(&p.sample(i as u64, &split(t).0, k).samples))
        .collect();
    columns(&format!("floor (median of {k})"), trajs, &preds)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::cv::Cv;

    #[test]
    fn cv_is_exact_on_straight_lines() {
        let t: Trajectory = std::array::from_fn(|i| [i as f64, 2.0 * i as f64, 100.0 - i as f64]);
        let e = evaluate(&[t, t], &Cv { history: 1 });
        assert!(e.per_point.iter().all(|m| m.mean.abs() < 1e-12));
        assert_eq!(e.ade.n, 2);
    }

    #[test]
    fn paired_differences_are_per_trajectory_with_their_standard_error() {
        // Truth at the origin; "base" is off by 1 on x everywhere, "other" by 2 on one
        // trajectory and 4 on the other: differences 1 and 3, mean 2, sample std √2, SE 1.
        let t: Trajectory = [[0.0; 3]; 20];
        let at = |x: f64| [[x, 0.0, 0.0]; HORIZON];
        let base = columns("gmr", &[t, t], &[at(1.0), at(1.0)]);
        let other = columns("gan", &[t, t], &[at(2.0), at(4.0)]);
        let text = paired_markdown(&[base.clone(), other], "gmr").expect("a gmr column");
        assert!(text.contains("| point | gan |"), "{text}");
        assert!(text.contains("| 1 | +2.000±1.000 |"), "{text}");
        assert!(text.contains("| ADE | +2.000±1.000 |"), "{text}");
        // Without the base column there is no table.
        assert!(paired_markdown(&[base], "cv").is_none());
    }
}

/// The simulated process as `touchdown eval` measures it: its floor, its calibration.
#[cfg(test)]
mod process_tests {
    use crate::core::msg::HORIZON;
    use crate::core::sampling::Design;
    use crate::formats::window_file::read_windows;
    use crate::predict::process::Process;
    use crate::predict::simulator::Kind;

    /// The mean of many rollouts is the best point prediction: it reproduces the floor the
    /// issue gives for the val sets (computed independently, by Monte Carlo of the process), and
    /// its spread is calibrated (coverage near 0.90 with many samples).
    #[test]
    fn many_rollouts_reproduce_the_floor_and_a_calibrated_spread() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
        let floors = [
            (
                "vertical",
                [
                    6.66, 8.37, 9.63, 10.44, 10.70, 11.12, 10.87, 9.81, 8.27, 6.37,
                ],
            ),
            (
                "linear",
                [4.87, 6.15, 7.24, 7.85, 8.08, 8.06, 7.92, 7.51, 6.85, 5.59],
            ),
        ];
        for (name, floor) in floors {
            let path = root.join(name).join("val.csv");
            let trajs = read_windows(&path).expect("val file");
            let p = Process::for_path(&path, 3).expect("kind from path");
            let e = crate::analysis::eval::evaluate_process(&trajs, &p, 1000);
            for (k, want) in floor.iter().enumerate() {
                let got = e.columns[0].per_point[k].mean;
                assert!(
                    (got - want).abs() <= 0.02 * want,
                    "{name} point {}: mean of 1000 rollouts {got:.3}, floor {want}",
                    k + 1
                );
                let c = e.coverage90[k];
                assert!(
                    (0.84..=0.95).contains(&c),
                    "{name} step {}: coverage {c}",
                    k + 1
                );
            }
        }
    }

    /// `touchdown eval --model floor`: the geometric median of many rollouts is the issue's
    /// floor on the vertical val set (tighter than the mean's 2% above), and at some points a
    /// model fitted to the data does better on these 300 windows than that best prediction, by
    /// chance: the floor is an expectation, each point's error on a finite set a draw.
    #[test]
    fn the_floor_is_the_median_of_rollouts_and_a_draw_on_a_finite_set() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let path = root.join("../shared/data/vertical/val.csv");
        let trajs = read_windows(&path).expect("val file");
        let p = Process::for_path(&path, 0).expect("kind from path");
        let floor = crate::analysis::eval::evaluate_floor(&trajs, &p, 1000);
        assert_eq!(floor.model, "floor (median of 1000)");
        let want = [
            6.66, 8.37, 9.63, 10.44, 10.70, 11.12, 10.87, 9.81, 8.27, 6.37,
        ];
        for (k, w) in want.iter().enumerate() {
            let got = floor.per_point[k].mean;
            assert!(
                (got - w).abs() <= 0.01 * w,
                "point {}: floor {got:.3}, issue's {w}",
                k + 1
            );
        }
        let gmr =
            crate::predict::gmr::model::GmrModel::load(&root.join("models/gmr-vertical/gmr.json"))
                .expect("shipped GMR");
        let g = crate::analysis::eval::evaluate(&trajs, &gmr);
        let beaten: Vec<usize> = (0..HORIZON)
            .filter(|&k| g.per_point[k].mean < floor.per_point[k].mean)
            .map(|k| k + 1)
            .collect();
        assert!(!beaten.is_empty(), "GMR beats the floor at no point");
        assert!(
            g.ade.mean > floor.ade.mean,
            "GMR's ADE {} below the floor's {}",
            g.ade.mean,
            floor.ade.mean
        );
    }

    /// Fresh simulated windows written and read back are the same flights, and the stratified
    /// design's mean of 20 rollouts is nearer the truth than plain antithetic pairs' on them:
    /// the gain `touchdown eval --noise` shows, resolved by 4,000 windows.
    #[test]
    fn stratified_rollouts_settle_faster_than_antithetic_pairs() {
        let trajs = crate::predict::simulator::windows(Kind::Vertical, 4000, 5);
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("vertical-fresh.csv");
        crate::formats::window_file::write_windows(&path, &trajs).expect("write");
        assert_eq!(read_windows(&path).expect("read back"), trajs);
        let ade = |design: Design| {
            let p = Process {
                kind: Kind::Vertical,
                seed: 9,
                design,
            };
            crate::analysis::eval::evaluate_process(&trajs, &p, 20).columns[0]
                .ade
                .mean
        };
        let (plain, lhs) = (ade(Design::Antithetic), ade(Design::Lhs));
        assert!(lhs < plain, "lhs {lhs:.4} vs antithetic {plain:.4}");
    }
}
