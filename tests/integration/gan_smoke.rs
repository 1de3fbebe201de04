//! The GAN end to end at smoke-test size: a few training steps in PyTorch (models/), export to
//! ONNX, load through ort in Rust, match PyTorch's outputs, and run as the `gan` stage.

use crate::common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use touchdown::core::msg::{HORIZON, Prediction, Window};
use touchdown::formats::message_tables::read_table;
use touchdown::pipeline::Pipeline;
use touchdown::predict::gan::Generator;

fn train_tiny(dir: &Path) -> PathBuf {
    let model = dir.join("model");
    let out = Command::new(common::python())
        .args([
            "-m",
            "touchdown_models.train",
            "--data",
            "../shared/data/vertical/val.csv",
            "--dt",
            "1",
        ])
        .args([
            "--epochs",
            "1",
            "--max-train",
            "64",
            "--hidden",
            "16",
            "--embedding",
            "8",
            "--seed",
            "3",
            // The shipped recipe (energy score, per-step noise) at smoke size.
            "--noise-dim",
            "20",
            "--energy-k",
            "4",
            "--augment",
            "dihedral",
        ])
        .arg("--out")
        .arg(dir.join("run"))
        .arg("--export-dir")
        .arg(&model)
        .current_dir(common::root())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "training failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    model
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    match v {
        serde_json::Value::Array(a) => a.iter().flat_map(floats).collect(),
        other => vec![other.as_f64().unwrap()],
    }
}

fn pipeline(model: &Path, out: &Path, dt: f64, max_batch: usize) -> Result<Pipeline, String> {
    let text = format!(
        r#"site = "gan"
[bus]
listen = []
[[sources]]
id = "sim"
type = "simulate"
output = "position"
kind = "vertical"
vehicles = 3
count = 6
rate = 0
seed = 1
[[stages]]
id = "window"
type = "window"
input = "position"
output = "window"
dt = {dt}
max_gap = 1.5
[[stages]]
id = "gan"
type = "gan"
input = "window"
output = "prediction/gan"
model = "{}"
samples = 20
max_batch = {max_batch}
[[sinks]]
id = "parquet"
type = "parquet"
inputs = ["window", "prediction/gan"]
dir = "{}"
"#,
        model.display(),
        out.display()
    );
    Pipeline::parse(&text, Path::new("gan.toml"), &[]).map_err(|e| e.to_string())
}

#[test]
fn a_briefly_trained_gan_loads_in_rust_matches_pytorch_and_runs_as_a_stage() {
    let dir = tempfile::tempdir().unwrap();
    let model = train_tiny(dir.path());

    // ONNX Runtime through ort gives PyTorch's outputs on the exported parity inputs.
    let mut g = Generator::open(&model, 1).unwrap();
    assert_eq!(g.dt, Some(1.0));
    let parity: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model.join("parity.json")).unwrap()).unwrap();
    let obs_flat = floats(&parity["inputs"]["obs"]);
    let z: Vec<f32> = floats(&parity["inputs"]["z"])
        .into_iter()
        .map(|v| v as f32)
        .collect();
    let want = floats(&parity["outputs"]["pred"]);
    let (tol, rel) = (
        parity["tolerance"].as_f64().unwrap(),
        parity["rel_tolerance"].as_f64().unwrap(),
    );
    let n = obs_flat.len() / (HORIZON * 3);
    assert_eq!(z.len(), n * g.noise_dim);
    let obs: Vec<[[f64; 3]; HORIZON]> = (0..n)
        .map(|i| std::array::from_fn(|t| std::array::from_fn(|a| obs_flat[i * 30 + t * 3 + a])))
        .collect();
    let got = g.predict(&obs, &z, 1).unwrap();
    assert!(n > 0, "parity.json has no windows");
    assert_eq!(got.len(), n, "one prediction a window");
    assert_eq!(want.len(), n * HORIZON * 3);
    let mut worst = 0.0f64;
    for (i, s) in got.iter().enumerate() {
        for t in 0..HORIZON {
            for a in 0..3 {
                let (g, w) = (s.samples[0][t][a], want[i * 30 + t * 3 + a]);
                worst = worst.max((g - w).abs());
                assert!(
                    (g - w).abs() <= tol + rel * w.abs(),
                    "window {i} point {t}: {g} vs {w}"
                );
            }
        }
    }
    eprintln!("Rust (ort) vs PyTorch: max abs difference {worst:.2e}");

    // Offline evaluation: four columns (mean, median, one sample, minADE), and a coverage share
    // per step.
    let trajs = touchdown::formats::window_file::read_windows(
        &common::root().join("../shared/data/vertical/val.csv"),
    )
    .unwrap();
    let ge =
        touchdown::analysis::eval::evaluate_gan(&trajs[..40], &mut g, 20, 0, Default::default())
            .unwrap();
    assert_eq!(ge.columns.len(), 4);
    assert_eq!(ge.coverage90.len(), HORIZON);
    assert!(ge.coverage90.iter().all(|c| (0.0..=1.0).contains(c)));
    // minADE@20 can only be at most the error of the first sample.
    assert!(ge.columns[3].ade.mean <= ge.columns[2].ade.mean + 1e-12);

    // As a stage: every window answered with 20 samples whose mean is the point prediction, and
    // the same noise per window whatever the batching.
    let run = |max_batch: usize| {
        let out = dir.path().join(format!("out-{max_batch}"));
        touchdown::runtime::run(&pipeline(&model, &out, 1.0, max_batch).unwrap(), None).unwrap();
        let windows: Vec<Window> = read_table(&out).unwrap();
        let preds: Vec<Prediction> = read_table(&out).unwrap();
        (windows, preds)
    };
    let (windows, preds) = run(64);
    assert_eq!(windows.len(), 6 * 11);
    assert_eq!(preds.len(), windows.len());
    for p in &preds {
        let s = p.samples.as_ref().unwrap();
        assert_eq!(s.len(), 20);
        for t in 0..HORIZON {
            let m: f64 = s.iter().map(|x| x[t][0]).sum::<f64>() / 20.0;
            assert!((m - p.points[t][0]).abs() < 1e-9);
        }
    }
    let (_, one_by_one) = run(1);
    let key = |v: &[Prediction]| -> BTreeMap<(String, u64), [[f64; 3]; HORIZON]> {
        v.iter()
            .map(|p| ((p.vehicle.clone(), p.window_seq), p.points))
            .collect()
    };
    let (a, b) = (key(&preds), key(&one_by_one));
    assert_eq!(a.len(), b.len());
    for (k, pa) in &a {
        for t in 0..HORIZON {
            for c in 0..3 {
                // Batched and single runs differ only by float32 rounding inside ONNX Runtime.
                assert!((pa[t][c] - b[k][t][c]).abs() < 1e-3, "{k:?}");
            }
        }
    }

    // A window stage at another dt is refused at start-up, as one typed error that says it once.
    let e = touchdown::runtime::run(
        &pipeline(&model, &dir.path().join("bad"), 0.5, 64).unwrap(),
        None,
    )
    .unwrap_err();
    match &e {
        touchdown::runtime::RunError::Build {
            source:
                touchdown::component::BuildError::DtMismatch {
                    model_dt, stage_dt, ..
                },
            ..
        } => assert_eq!((*model_dt, *stage_dt), (1.0, 0.5)),
        other => panic!("expected a dt mismatch at build, got {other:?}"),
    }
    let text = format!("{:#}", anyhow::Error::from(e));
    assert_eq!(text.matches("dt = 1 s").count(), 1, "{text}");
}
