//! Components as separate processes give the same rows as the same pipeline in one process:
//! over zenoh TCP on 127.0.0.1, over iceoryx2 shared memory, and mixed (some links local to a
//! host, others across hosts over zenoh).

use crate::common;

use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{Guard, bin, free_port, root};
use touchdown::core::msg::{Position, Prediction, Score, Window};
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

/// Runs each component of the demo as its own `touchdown stage` process, with `sets` added,
/// into `out`; returns the directory of their logs.
fn run_stages(tag: &str, out: &std::path::Path, sets: &[&str]) -> std::path::PathBuf {
    let ports: Vec<u16> = (0..12).map(|_| free_port()).collect();
    let site = format!("{tag}{}", ports[0]);
    // Start consumers first, producers last, each connected to every process started before it;
    // the liveliness handshake makes the order irrelevant, so it is reversed for one of them.
    let order = [
        "parquet",
        "accuracy",
        "error-cv",
        "error-gmr",
        "error-gan",
        "score",
        "surprise",
        "cv",
        "gmr",
        "gan",
        "window",
        "replay",
    ];
    // Each stage's log, kept under out/ (not the temporary directory) to read after a failure.
    let logs = root().join("out/test-logs/multiprocess").join(&site);
    std::fs::create_dir_all(&logs).unwrap();
    let mut procs = Vec::new();
    for (i, id) in order.iter().enumerate() {
        let mut cmd = Command::new(bin());
        cmd.args(["stage", id, "--pipeline", "pipelines/demo.toml"])
            .args(["--listen", &format!("tcp/127.0.0.1:{}", ports[i])])
            .args(["--set", &format!("site=\"{site}\"")])
            .args(["--set", &format!("parquet.dir=\"{}\"", out.display())])
            .current_dir(root())
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdout(Stdio::null())
            .stderr(log_file(&logs, id));
        for s in sets {
            cmd.args(["--set", s]);
        }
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
    logs
}

/// The in-process run's tables against the stage processes': the same rows.
fn assert_same_rows(one: &std::path::Path, many: &std::path::Path) {
    let a = predictions(one);
    let b = predictions(many);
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
    let pa: Vec<Position> = read_table(one).unwrap();
    let pb: Vec<Position> = read_table(many).unwrap();
    assert_eq!(pa.len(), pb.len());
    let key = |p: &Position| {
        (
            p.vehicle.clone(),
            p.seq,
            p.t_ns,
            p.point().map(f64::to_bits),
        )
    };
    let mut ka: Vec<_> = pa.iter().map(key).collect();
    let mut kb: Vec<_> = pb.iter().map(key).collect();
    ka.sort();
    kb.sort();
    assert_eq!(ka, kb, "positions differ");
    let wa: Vec<Window> = read_table(one).unwrap();
    let wb: Vec<Window> = read_table(many).unwrap();
    let wkey = |w: &Window| {
        (
            w.vehicle.clone(),
            w.seq,
            w.t_last_ns,
            format!("{:?}", w.points),
        )
    };
    let mut ka: Vec<_> = wa.iter().map(wkey).collect();
    let mut kb: Vec<_> = wb.iter().map(wkey).collect();
    ka.sort();
    kb.sort();
    assert_eq!(ka, kb, "windows differ");
    let sa: Vec<Score> = read_table(one).unwrap();
    let sb: Vec<Score> = read_table(many).unwrap();
    let skey = |s: &Score| (s.model.clone(), s.vehicle.clone(), s.window_seq);
    let sa: BTreeMap<_, f64> = sa.iter().map(|s| (skey(s), s.score)).collect();
    let sb: BTreeMap<_, f64> = sb.iter().map(|s| (skey(s), s.score)).collect();
    assert_eq!(sa.keys().collect::<Vec<_>>(), sb.keys().collect::<Vec<_>>());
    for (k, x) in &sa {
        // The GAN's points differ by float32 rounding (above); its score may too.
        assert!(
            (x - sb[k]).abs() < 1e-3,
            "score {k:?} differs: {x} vs {}",
            sb[k]
        );
    }
}

/// The topics a stage's log says it took over shared memory (empty: none).
fn local_links(logs: &std::path::Path, id: &str) -> String {
    let log = std::fs::read_to_string(logs.join(format!("{id}.log"))).unwrap();
    log.lines()
        .find(|l| l.contains("shared memory (iceoryx2) for the links local to this host"))
        .and_then(|l| l.split("local=").nth(1))
        .unwrap_or("")
        .to_string()
}

#[test]
fn stages_in_separate_processes_predict_exactly_what_one_process_does() {
    let one = tempfile::tempdir().unwrap();
    touchdown::runtime::run(&common::demo(one.path(), &[]), None).unwrap();
    let many = tempfile::tempdir().unwrap();
    let logs = run_stages("mp", many.path(), &[]);
    assert_eq!(local_links(&logs, "window"), "", "zenoh only by default");
    assert_same_rows(one.path(), many.path());
}

#[test]
fn stages_over_shared_memory_give_the_rows_of_one_process() {
    let one = tempfile::tempdir().unwrap();
    touchdown::runtime::run(&common::demo(one.path(), &[]), None).unwrap();
    let many = tempfile::tempdir().unwrap();
    let logs = run_stages("shm", many.path(), &["bus.local=\"iceoryx2\""]);
    assert_eq!(local_links(&logs, "replay"), r#"["position"]"#);
    assert_eq!(
        local_links(&logs, "score"),
        r#"["window", "prediction/cv", "prediction/gan", "prediction/gmr", "score"]"#
    );
    assert_same_rows(one.path(), many.path());
}

#[test]
fn sources_and_window_over_shared_memory_predictors_over_zenoh_give_the_same_rows() {
    let one = tempfile::tempdir().unwrap();
    touchdown::runtime::run(&common::demo(one.path(), &[]), None).unwrap();
    let many = tempfile::tempdir().unwrap();
    // The predictors and the score stage on another host: the position link stays local
    // (replay, window and parquet on this one), every other link crosses over zenoh.
    let logs = run_stages(
        "mix",
        many.path(),
        &[
            "bus.local=\"iceoryx2\"",
            "cv.host=\"edge-b\"",
            "gmr.host=\"edge-b\"",
            "gan.host=\"edge-b\"",
            "score.host=\"edge-b\"",
        ],
    );
    assert_eq!(local_links(&logs, "replay"), r#"["position"]"#);
    assert_eq!(local_links(&logs, "window"), r#"["position"]"#);
    assert_eq!(local_links(&logs, "parquet"), r#"["position"]"#);
    for id in ["cv", "gmr", "gan", "score"] {
        assert_eq!(local_links(&logs, id), "", "{id} is on another host");
    }
    assert_same_rows(one.path(), many.path());
}
