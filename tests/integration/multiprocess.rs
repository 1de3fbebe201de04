//! Components as separate processes over zenoh TCP on 127.0.0.1 give the same predictions as
//! the same pipeline in one process.

use crate::common;

use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{Guard, bin, free_port, root};
use touchdown::core::msg::{Position, Prediction};
use touchdown::formats::message_tables::read_table;

type Key = (String, String, u64, i64);

fn predictions(dir: &std::path::Path) -> BTreeMap<Key, Prediction> {
    let rows: Vec<Prediction> = read_table(dir).unwrap();
    let n = rows.len();
    let map: BTreeMap<Key, Prediction> = rows
        .into_iter()
        .map(|p| {
            (
                (
                    p.model.clone(),
                    p.vehicle.clone(),
                    p.window_seq,
                    p.t_last_ns,
                ),
                p,
            )
        })
        .collect();
    assert_eq!(map.len(), n, "duplicate predictions");
    map
}

fn log_file(dir: &std::path::Path, id: &str) -> std::fs::File {
    std::fs::File::create(dir.join(format!("{id}.log"))).unwrap()
}

#[test]
fn stages_in_separate_processes_predict_exactly_what_one_process_does() {
    let one = tempfile::tempdir().unwrap();
    touchdown::runtime::run(&common::demo(one.path(), &[]), None).unwrap();

    let many = tempfile::tempdir().unwrap();
    let ports: Vec<u16> = (0..7).map(|_| free_port()).collect();
    let site = format!("mp{}", ports[0]);
    // Start consumers first, producers last, each connected to every process started before it;
    // the liveliness handshake makes the order irrelevant, so it is reversed for one of them.
    let order = ["parquet", "score", "cv", "gmr", "gan", "window", "replay"];
    // Each stage's log, kept under out/ (not the temporary directory) to read after a failure.
    let logs = root().join("out/test-logs/multiprocess").join(&site);
    std::fs::create_dir_all(&logs).unwrap();
    let mut procs = Vec::new();
    for (i, id) in order.iter().enumerate() {
        let mut cmd = Command::new(bin());
        cmd.args(["stage", id, "--pipeline", "pipelines/demo.toml"])
            .args(["--listen", &format!("tcp/127.0.0.1:{}", ports[i])])
            .args(["--set", &format!("site=\"{site}\"")])
            .args([
                "--set",
                &format!("parquet.dir=\"{}\"", many.path().display()),
            ])
            .current_dir(root())
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(log_file(&logs, id));
        for p in &ports[..i] {
            cmd.args(["--connect", &format!("tcp/127.0.0.1:{p}")]);
        }
        procs.push((id, Guard::spawn(&mut cmd)));
    }
    for (id, p) in procs.iter_mut().rev() {
        let st = p.wait_or(
            Duration::from_secs(120),
            &format!("stage {id} (logs in {})", logs.display()),
        );
        assert!(
            st.success(),
            "stage {id} exited with {st} (logs in {})",
            logs.display()
        );
    }

    let a = predictions(one.path());
    let b = predictions(many.path());
    assert!(a.len() > 1000);
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, pa) in &a {
        if k.0 == "gan" {
            // Same noise per window, but batches form differently across processes, and ONNX
            // Runtime's float32 kernels may round differently by batch size: equal to 1e-5 m.
            for (p, q) in pa.points.iter().flatten().zip(b[k].points.iter().flatten()) {
                assert!(
                    (p - q).abs() < 1e-5,
                    "gan prediction {k:?} differs: {p} vs {q}"
                );
            }
        } else {
            assert_eq!(pa.points, b[k].points, "prediction {k:?} differs");
            assert_eq!(pa.cov, b[k].cov, "covariance of {k:?} differs");
        }
    }
    let pa: Vec<Position> = read_table(one.path()).unwrap();
    let pb: Vec<Position> = read_table(many.path()).unwrap();
    assert_eq!(pa.len(), pb.len());
}
