//! Every GAN model the repository ships (`models/gan-*`) loads through ort with the interface the
//! `gan` and `score` stages expect, and gives the PyTorch outputs its export recorded in
//! `parity.json` (generator as encoder then decoder, and discriminator), within the file's own
//! tolerance: a model replaced by hand without re-exporting fails here.

use crate::common;

use touchdown::core::msg::{HORIZON, Point};
use touchdown::predict::gan::{Discriminator, Generator};

fn floats(v: &serde_json::Value) -> Vec<f64> {
    match v {
        serde_json::Value::Array(a) => a.iter().flat_map(floats).collect(),
        other => vec![other.as_f64().expect("a number")],
    }
}

fn windows(flat: &[f64], points: usize) -> Vec<Vec<Point>> {
    flat.chunks(points * 3)
        .map(|w| w.chunks(3).map(|p| [p[0], p[1], p[2]]).collect())
        .collect()
}

#[test]
fn every_shipped_gan_matches_its_parity_file() {
    let mut dirs: Vec<_> = std::fs::read_dir(common::root().join("models"))
        .expect("models/")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("gan-"))
        })
        .collect();
    dirs.sort();
    assert!(
        dirs.len() >= 4,
        "expected the four shipped GANs, found {dirs:?}"
    );
    for dir in &dirs {
        let name = dir.display();
        let parity: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("parity.json")).expect("parity.json"),
        )
        .expect("parity JSON");
        let tol = parity["tolerance"].as_f64().expect("tolerance");
        let rel = parity["rel_tolerance"].as_f64().expect("rel_tolerance");
        let close = |got: f64, want: f64| (got - want).abs() <= tol + rel * want.abs();

        let mut g = Generator::open(dir, 1).unwrap_or_else(|e| panic!("{name}: {e}"));
        let obs: Vec<[Point; HORIZON]> = windows(&floats(&parity["inputs"]["obs"]), HORIZON)
            .into_iter()
            .map(|w| std::array::from_fn(|t| w[t]))
            .collect();
        let z: Vec<f32> = floats(&parity["inputs"]["z"])
            .into_iter()
            .map(|v| v as f32)
            .collect();
        assert_eq!(z.len(), obs.len() * g.noise_dim, "{name}: noise size");
        let want = floats(&parity["outputs"]["pred"]);
        let got = g
            .predict(&obs, &z, 1)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        // One answer a window, each of one sample, and as many as the parity file recorded.
        assert!(!obs.is_empty(), "{name}: parity.json has no windows");
        assert_eq!(got.len(), obs.len(), "{name}: predictions");
        assert_eq!(
            want.len(),
            obs.len() * HORIZON * 3,
            "{name}: recorded outputs"
        );
        assert!(got.iter().all(|s| s.samples.len() == 1), "{name}: samples");
        for (i, s) in got.iter().enumerate() {
            for t in 0..HORIZON {
                for a in 0..3 {
                    let (gv, wv) = (s.samples[0][t][a], want[i * 30 + t * 3 + a]);
                    assert!(close(gv, wv), "{name}: window {i} point {t}: {gv} vs {wv}");
                }
            }
        }

        let mut d = Discriminator::open(dir).unwrap_or_else(|e| panic!("{name}: {e}"));
        let trajs = windows(&floats(&parity["inputs"]["traj"]), 2 * HORIZON);
        let halves: Vec<([Point; HORIZON], [Point; HORIZON])> = trajs
            .iter()
            .map(|t| {
                (
                    std::array::from_fn(|k| t[k]),
                    std::array::from_fn(|k| t[HORIZON + k]),
                )
            })
            .collect();
        let scores = d
            .score(halves.iter().map(|(o, f)| (o, f)))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let want = floats(&parity["outputs"]["score"]);
        assert!(!trajs.is_empty(), "{name}: parity.json has no trajectories");
        assert_eq!(scores.len(), trajs.len(), "{name}: scores");
        assert_eq!(scores.len(), want.len(), "{name}: scores");
        for (i, (gv, wv)) in scores.iter().zip(&want).enumerate() {
            assert!(close(*gv, *wv), "{name}: score {i}: {gv} vs {wv}");
        }
    }
}
