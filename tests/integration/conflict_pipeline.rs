//! Stage `conflict` in a whole pipeline over a real zenoh session: two flights on a collision
//! course (a log written here: both cross the pad's centre at the same height at t = 3 s) and a
//! third far away, replayed, windowed, predicted by constant velocity, judged, and read back
//! from Parquet.

use std::io::Write;
use std::path::Path;

use touchdown::core::msg::{Conflict, Prediction};
use touchdown::formats::message_tables::read_table;

/// Two flights on a collision course and a third far away, 10 Hz for 6 s: a flies +x, b flies
/// −y, crossing (0, 0) at 5 m height at t = 3 s.
fn write_pair(log: &Path) {
    let mut f = std::fs::File::create(log).unwrap();
    writeln!(f, "flight_id,t,x,y,z").unwrap();
    for i in 0..=60 {
        let t = i as f64 * 0.1;
        writeln!(f, "a,{t:.1},{:.3},0,5", -9.0 + 3.0 * t).unwrap();
        writeln!(f, "b,{t:.1},0,{:.3},5", 9.0 - 3.0 * t).unwrap();
        writeln!(f, "far,{t:.1},400,400,5").unwrap();
    }
}

/// replay → window → cv → conflict, conflicts and predictions to Parquet under `out`.
fn pipeline(site: &str, log: &Path, out: &Path, bus: &str) -> String {
    format!(
        r#"
site = "{site}"
[bus]
{bus}
[[sources]]
id = "replay"
type = "replay"
output = "position"
path = "{}"
speed = 0
[[stages]]
id = "window"
type = "window"
input = "position"
output = "window"
dt = 0.1
max_gap = 0.5
[[stages]]
id = "cv"
type = "cv"
input = "window"
output = "prediction/cv"
[[stages]]
id = "conflict"
type = "conflict"
inputs = ["prediction/cv"]
output = "conflict"
[[sinks]]
id = "parquet"
type = "parquet"
inputs = ["prediction/cv", "conflict"]
dir = "{}"
"#,
        log.display(),
        out.display()
    )
}

#[test]
fn a_collision_course_is_caught_before_it_and_a_distant_vehicle_never_is() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("pair.csv");
    write_pair(&log);
    let out = dir.path().join("out");
    let text = pipeline("conflict-test", &log, &out, "listen = []");
    let p =
        touchdown::pipeline::Pipeline::parse(&text, std::path::Path::new("c.toml"), &[]).unwrap();
    touchdown::runtime::run(&p, None).unwrap();
    let predictions: Vec<Prediction> = read_table(&out).unwrap();
    assert!(predictions.len() > 100, "{}", predictions.len());
    let conflicts: Vec<Conflict> = read_table(&out).unwrap();
    assert!(!conflicts.is_empty(), "no conflict row");
    assert!(
        conflicts
            .iter()
            .all(|c| (c.vehicle_a.as_str(), c.vehicle_b.as_str()) == ("a", "b")),
        "{conflicts:?}"
    );
    // The first alert comes before the loss of separation. With u = 3 − t the relative state
    // is s = −3u·(1, 1), v = (3, 3): modified tau (DTHR² − 18u²)/(−18u) = u − 4/(18u) reaches
    // TTHR = 1 s at u = 1.187, so the volume is violated from t = 1.813 s. The first window
    // (t = 0.9 s) already projects it 0.92 s ahead: `caution` (within 1 s), then `warning`
    // once it is 0.5 s away.
    let first = conflicts
        .iter()
        .find(|c| c.level != "none")
        .expect("an alert");
    let t_alert = first.t_ns as f64 * 1e-9;
    let t_violation = first.t_violation_ns.expect("a predicted violation time") as f64 * 1e-9;
    assert!(
        (0.85..0.95).contains(&t_alert),
        "alert at {t_alert} s: {first:?}"
    );
    assert_eq!(first.level, "caution", "{first:?}");
    assert!(
        (1.80..1.83).contains(&t_violation),
        "violation at {t_violation} s"
    );
    assert_eq!(first.probability, 1.0);
    let warning = conflicts
        .iter()
        .find(|c| c.level == "warning")
        .expect("a warning");
    let t_warning = warning.t_ns as f64 * 1e-9;
    // 1.813 − 0.5 = 1.313 s: the first window after it.
    assert!(
        (1.35..1.45).contains(&t_warning),
        "warning at {t_warning} s"
    );
    // Once they have passed and diverge, the conflict ends.
    assert_eq!(conflicts.last().unwrap().level, "none", "{conflicts:?}");
}

/// An application hears the conflicts: the eclipse-zenoh Python client, subscribed before the
/// pipeline starts (it listens, the pipeline connects to it), decodes each conflict message and
/// validates it against `schemas/wire/` alone, and they are the rows the sink kept.
#[test]
fn a_python_zenoh_client_decodes_the_conflicts_from_the_schemas_alone() {
    use std::process::{Command, Stdio};
    use std::time::Duration;

    use crate::common::{Guard, bin, free_port, python, root, wait_until};

    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("pair.csv");
    write_pair(&log);
    let out = dir.path().join("out");
    let port = free_port();
    let site = format!("cf{port}");
    let ready = dir.path().join("subscribed");
    let sub = Command::new(python())
        .arg(root().join("tests/peers/zenoh_subscriber.py"))
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(["--key", &format!("touchdown/{site}/conflict/**")])
        .arg("--schemas")
        .arg(root().join("schemas/wire"))
        .args([
            "--schema",
            "touchdown.conflict.v1",
            "--count",
            "3",
            "--timeout",
            "60",
        ])
        .arg("--ready-file")
        .arg(&ready)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_until(
        "the Python client's subscription",
        Duration::from_secs(30),
        || ready.exists(),
    );
    let file = dir.path().join("conflict.toml");
    std::fs::write(&file, pipeline(&site, &log, &out, "")).unwrap();
    let mut run = Guard::spawn(
        Command::new(bin())
            .args(["run"])
            .arg(&file)
            .args(["--no-listen", "--connect", &format!("tcp/127.0.0.1:{port}")])
            // Real time: the first conflict comes 0.9 s in, long after the link is up.
            .args(["--set", "replay.speed=1"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let st = run.wait(Duration::from_secs(60));
    assert!(st.success(), "pipeline exited with {st}");
    let sub = sub.wait_with_output().unwrap();
    assert!(
        sub.status.success(),
        "python subscriber failed: {}",
        String::from_utf8_lossy(&sub.stderr)
    );
    let heard: Vec<serde_json::Value> = String::from_utf8(sub.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(heard.len(), 3);
    let rows: Vec<Conflict> = read_table(&out).unwrap();
    for (h, row) in heard.iter().zip(&rows) {
        assert_eq!(h["schema"], "touchdown.conflict.v1");
        assert_eq!(
            h["key"].as_str().unwrap(),
            format!("touchdown/{site}/conflict/a/b")
        );
        let msg: Conflict = serde_json::from_value(h["msg"].clone()).unwrap();
        assert_eq!(&msg, row, "what the client decoded vs the Parquet row");
    }
}

/// The README's conflict commands as written, in a scratch directory laid out like a checkout
/// (its `pipelines/conflict.toml`, the models and the demo's flights): pairs of the demo's
/// flights with a known truth, the pipeline run on them (the 0.3-s GAN with 20 samples, GMR,
/// cv), then the evaluation. Every model sent alerts, the GAN's predictions carry 20 samples,
/// and the evaluation's counts hold together: reachable and unreachable conflicts add up to
/// the truth, caught ones are at most the reachable, and each sampled model's curve catches no
/// more as p_alert rises.
#[test]
fn the_readme_conflict_commands_run_and_score_against_the_truth() {
    use crate::common::{doc_block, root, touchdown_in};

    let block = doc_block("README.md", "conflicts");
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("pipelines")).unwrap();
    std::fs::copy(
        root().join("pipelines/conflict.toml"),
        dir.path().join("pipelines/conflict.toml"),
    )
    .unwrap();
    for d in ["models", "data", ".tools"] {
        std::os::unix::fs::symlink(root().join(d), dir.path().join(d)).unwrap();
    }
    let mut said = String::new();
    for line in block.lines().filter(|l| !l.trim().is_empty()) {
        let words: Vec<&str> = line.split('#').next().unwrap().split_whitespace().collect();
        assert_eq!(words[0], "touchdown", "{line}");
        said.push_str(&touchdown_in(dir.path(), &words[1..]));
    }
    let record = dir.path().join("out/conflict");
    let predictions: Vec<Prediction> = read_table(&record).unwrap();
    let gan: Vec<&Prediction> = predictions.iter().filter(|p| p.model == "gan").collect();
    assert!(!gan.is_empty());
    assert!(
        gan.iter()
            .all(|p| p.dt == 0.3 && p.samples.as_ref().is_some_and(|s| s.len() == 20)),
        "the GAN's predictions at 0.3 s with 20 samples"
    );
    let conflicts: Vec<Conflict> = read_table(&record).unwrap();
    for m in ["cv", "gmr", "gan"] {
        assert!(
            conflicts.iter().any(|c| c.model == m && c.level != "none"),
            "no alert from {m}"
        );
    }
    // The evaluation again, on the record the run kept, as JSON.
    let json = dir.path().join("eval.json");
    touchdown_in(
        dir.path(),
        &[
            "conflicts",
            "eval",
            "out/conflict-demo.parquet",
            "--record",
            "out/conflict",
            "--json",
            &json.display().to_string(),
        ],
    );
    let e: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let truth = e["truth_conflicts"].as_u64().unwrap();
    assert!(truth > 0, "{e}");
    for s in e["live"].as_array().unwrap() {
        let n = |k: &str| s[k].as_u64().unwrap();
        assert_eq!(n("reachable") + n("unreachable"), truth, "{s}");
        assert!(n("caught") <= n("reachable"), "{s}");
        assert!(n("false_alerts") <= n("alerts"), "{s}");
    }
    for m in ["gmr", "gan"] {
        let points: Vec<&serde_json::Value> = e["curve"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|s| s["model"] == m)
            .collect();
        assert!(points.len() > 2, "{m}: {e}");
        // A higher p_alert alerts on a subset of the assessments: it catches no more and
        // alerts falsely for no longer.
        let caught: Vec<u64> = points
            .iter()
            .map(|s| s["caught"].as_u64().unwrap())
            .collect();
        assert!(caught.windows(2).all(|w| w[0] >= w[1]), "{m}: {caught:?}");
        let false_s: Vec<f64> = points
            .iter()
            .map(|s| s["false_seconds_per_hour"].as_f64().unwrap())
            .collect();
        assert!(
            false_s.windows(2).all(|w| w[0] >= w[1] - 1e-9),
            "{m}: {false_s:?}"
        );
    }
    assert!(said.contains("caught / reachable"), "{said}");
}
