//! ONNX Runtime through `ort` (load-dynamic): the library is found, a model's interface is
//! checked at load with clear errors, and inference runs.

use crate::common;

use std::process::Command;

use ort::value::Tensor;
use touchdown::predict::onnx::{Model, Port};

const OBS: Port = Port {
    name: "obs",
    dims: &[None, Some(10), Some(3)],
};
const Z: Port = Port {
    name: "z",
    dims: &[None, Some(8)],
};
const PRED: Port = Port {
    name: "pred",
    dims: &[None, Some(10), Some(3)],
};

fn fixtures() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(common::python())
        .arg(common::root().join("tests/peers/onnx_fixtures.py"))
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    dir
}

#[test]
fn a_model_with_the_expected_interface_loads_and_runs() {
    let dir = fixtures();
    let mut m = Model::open(&dir.path().join("good.onnx"), &[OBS, Z], &[PRED], 1).unwrap();
    assert_eq!(m.meta("dt").unwrap(), "0.1");
    assert!(m.meta("nope").unwrap_err().to_string().contains("nope"));
    let b = 2;
    let obs: Vec<f32> = (0..b * 30).map(|i| i as f32).collect();
    let z: Vec<f32> = vec![1.0; 8].into_iter().chain(vec![-2.0; 8]).collect();
    let outputs = m
        .session
        .run(ort::inputs![
            "obs" => Tensor::from_array(([b, 10, 3], obs.clone())).unwrap(),
            "z" => Tensor::from_array(([b, 8], z)).unwrap(),
        ])
        .unwrap();
    let (shape, pred) = outputs["pred"].try_extract_tensor::<f32>().unwrap();
    assert_eq!(**shape, [2, 10, 3]);
    for i in 0..b * 30 {
        let shift = if i < 30 { 1.0 } else { -2.0 };
        assert_eq!(pred[i], obs[i] + shift);
    }
}

#[test]
fn wrong_names_shapes_and_types_are_refused_naming_the_problem() {
    let dir = fixtures();
    for (file, want) in [
        ("wrong_name.onnx", "input \"x\" where \"obs\" was expected"),
        (
            "wrong_shape.onnx",
            "input \"obs\" has shape [?,8,3], expected [?,10,3]",
        ),
        ("wrong_type.onnx", "expected float32"),
    ] {
        let path = dir.path().join(file);
        let e = Model::open(&path, &[OBS, Z], &[PRED], 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains(file) && e.contains(want), "{file}: {e}");
    }
    let e = Model::open(&dir.path().join("absent.onnx"), &[OBS, Z], &[PRED], 1)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("absent.onnx") && e.contains("no such file"),
        "{e}"
    );
}
