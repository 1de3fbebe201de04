//! Fitting, saving, loading and running GMR models through the CLI and the pipeline.

use crate::common;

use std::process::Command;

use common::{bin, root};
use touchdown::predict::gmr::model::GmrModel;

fn fit_small(out: &std::path::Path) -> std::path::PathBuf {
    let st = Command::new(bin())
        .args([
            "fit",
            "gmr",
            "--data",
            "../shared/data/vertical/val.csv",
            "--dt",
            "1",
        ])
        .args([
            "--components",
            "2",
            "--restarts",
            "1",
            "--convention",
            "both",
            "--seed",
            "5",
        ])
        .arg("--out")
        .arg(out)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "fit failed: {}",
        String::from_utf8_lossy(&st.stderr)
    );
    out.join("gmr.json")
}

#[test]
fn a_fitted_model_records_its_provenance_and_beats_cv_on_its_validation_flights() {
    let dir = tempfile::tempdir().unwrap();
    let path = fit_small(&dir.path().join("small"));
    let m = GmrModel::load(&path).unwrap();
    let f = &m.file;
    assert_eq!(f.dt, Some(1.0));
    assert_eq!(f.components, 2);
    assert_eq!(
        f.training.train_trajectories + f.training.val_trajectories,
        300
    );
    assert_eq!(f.training.val_flights.len(), 60);
    assert_eq!(f.val_ade.len(), 10);
    let gmr: f64 = f.val_ade.iter().sum();
    let cv: f64 = f.val_ade_cv.iter().sum();
    assert!(gmr < cv, "GMR {gmr} vs CV {cv}");
    // Same seed, same model.
    let again = fit_small(&dir.path().join("again"));
    assert_eq!(GmrModel::load(&again).unwrap().file.means, f.means);
}

#[test]
fn models_with_wrong_dimensions_or_dt_are_refused_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let path = fit_small(&dir.path().join("m"));
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    v["means"][0].as_array_mut().unwrap().pop();
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, v.to_string()).unwrap();
    let e = GmrModel::load(&bad).unwrap_err().to_string();
    assert!(e.contains("bad.json") && e.contains("dimensions"), "{e}");

    // The model has dt = 1 s; the demo's window stage has dt = 0.1 s.
    let text = std::fs::read_to_string(root().join("pipelines/demo.toml")).unwrap()
        + &format!(
            "\n[[stages]]\nid = \"gmr2\"\ntype = \"gmr\"\ninput = \"window\"\noutput = \"prediction/gmr2\"\nmodel = \"{}\"\n",
            path.display()
        );
    let p = touchdown::pipeline::Pipeline::parse(
        &text,
        &root().join("pipelines/x.toml"),
        &["bus.listen=[]".parse().unwrap()],
    )
    .unwrap();
    let e = format!(
        "{:#}",
        anyhow::Error::from(touchdown::runtime::run(&p, None).unwrap_err())
    );
    assert!(
        e.contains("gmr2") && e.contains("dt = 1 s") && e.contains("dt = 0.1 s"),
        "{e}"
    );
}
