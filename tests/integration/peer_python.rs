//! External interfaces against real peers: the eclipse-zenoh Python client subscribes to a
//! running pipeline and decodes its predictions from the schema files alone; pyarrow and DuckDB
//! read the Parquet it wrote after a SIGTERM.

use crate::common;

use std::collections::HashMap;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{Guard, bin, files_under, free_port, python, root};
use touchdown::core::msg::{Position, Prediction, Window};
use touchdown::formats::message_tables::read_table;

#[test]
fn python_client_decodes_live_predictions_and_pyarrow_duckdb_read_the_parquet_after_sigterm() {
    let out = tempfile::tempdir().unwrap();
    let port = free_port();
    let site = format!("py{port}");
    let summary = out.path().join("summary.json");
    let data = out.path().join("data");
    let mut pipeline = Guard::spawn(
        Command::new(bin())
            .args([
                "run",
                "pipelines/demo.toml",
                "--listen",
                &format!("tcp/127.0.0.1:{port}"),
            ])
            .args(["--set", "replay.speed=1", "--set", "parquet.batch_rows=64"])
            .args([
                "--set",
                &format!("site=\"{site}\""),
                "--set",
                &format!("parquet.dir=\"{}\"", data.display()),
            ])
            .arg("--summary-json")
            .arg(&summary)
            .current_dir(root())
            .stdout(Stdio::null()),
    );

    let sub = Command::new(python())
        .arg(root().join("tests/peers/zenoh_subscriber.py"))
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(["--key", &format!("touchdown/{site}/prediction/**")])
        .arg("--schemas")
        .arg(root().join("schemas/wire"))
        .args(["--count", "20", "--timeout", "90"])
        .output()
        .unwrap();
    assert!(
        sub.status.success(),
        "python subscriber failed: {}",
        String::from_utf8_lossy(&sub.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8(sub.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 20);
    for l in &lines {
        let msg = &l["msg"];
        let vehicle = msg["vehicle"].as_str().unwrap();
        let model = msg["model"].as_str().unwrap();
        assert!(["cv", "gmr", "gan"].contains(&model), "{model}");
        assert_eq!(
            l["key"].as_str().unwrap(),
            format!("touchdown/{site}/prediction/{model}/{vehicle}")
        );
        assert_eq!(msg["points"].as_array().unwrap().len(), 10);
    }

    // SIGTERM: the source stops, the rest drain, the sink closes its files, exit 0.
    pipeline.sigterm();
    let st = pipeline.wait(Duration::from_secs(60));
    assert!(st.success(), "pipeline exited with {st}");
    let files = files_under(&data);
    assert!(
        files.iter().all(|f| !f.to_string_lossy().ends_with(".tmp")),
        "left a temporary file: {files:?}"
    );

    // Nothing accepted was lost: the table has every position the source published.
    let reports: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let sent: HashMap<String, u64> = reports
        .iter()
        .map(|r| {
            (
                r["id"].as_str().unwrap().to_string(),
                r["counters"]["sent"].as_u64().unwrap(),
            )
        })
        .collect();
    let positions: Vec<Position> = read_table(&data).unwrap();
    let windows: Vec<Window> = read_table(&data).unwrap();
    let predictions: Vec<Prediction> = read_table(&data).unwrap();
    assert_eq!(positions.len() as u64, sent["replay"]);
    assert_eq!(windows.len() as u64, sent["window"]);
    assert_eq!(
        predictions.len() as u64,
        sent["cv"] + sent["gmr"] + sent["gan"]
    );
    assert!(
        positions.len() < 28690,
        "SIGTERM came after the whole replay; the test proves nothing"
    );

    // What Python decoded is what was stored.
    let stored: HashMap<(String, String, u64), &Prediction> = predictions
        .iter()
        .map(|p| ((p.model.clone(), p.vehicle.clone(), p.window_seq), p))
        .collect();
    for l in &lines {
        let m: Prediction = serde_json::from_value(l["msg"].clone()).unwrap();
        assert_eq!(
            stored[&(m.model.clone(), m.vehicle.clone(), m.window_seq)],
            &m
        );
    }

    // pyarrow and DuckDB read the same tables.
    let r = Command::new(python())
        .arg(root().join("tests/peers/read_parquet.py"))
        .arg(&data)
        .output()
        .unwrap();
    assert!(
        r.status.success(),
        "read_parquet.py: {}",
        String::from_utf8_lossy(&r.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    for (table, n) in [
        ("position", positions.len()),
        ("window", windows.len()),
        ("prediction", predictions.len()),
    ] {
        assert_eq!(
            v[table]["pyarrow_rows"].as_u64().unwrap() as usize,
            n,
            "{table} via pyarrow"
        );
        assert_eq!(
            v[table]["duckdb_rows"].as_u64().unwrap() as usize,
            n,
            "{table} via duckdb"
        );
        assert_eq!(v[table]["dates"].as_array().unwrap().len(), 1);
    }
    let sum_x1: f64 = predictions.iter().map(|p| p.points[0][0]).sum();
    assert!((v["prediction"]["sum_x1"].as_f64().unwrap() - sum_x1).abs() < 1e-9);
}

/// A site whose stages talk over shared memory: the gateway puts its predictions on zenoh, and
/// the Python client, which the gateway waits for, decodes every one of them (as many as the
/// Parquet table holds), each producer's end of stream after its data.
#[test]
fn python_client_hears_every_prediction_through_the_gateway_of_a_shared_memory_site() {
    let out = tempfile::tempdir().unwrap();
    let port = free_port();
    let site = format!("gw{port}");
    let data = out.path().join("data");
    let logs = root().join("out/test-logs/gateway").join(&site);
    std::fs::create_dir_all(&logs).unwrap();
    let sub = Command::new(python())
        .arg(root().join("tests/peers/zenoh_subscriber.py"))
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(["--key", &format!("touchdown/{site}/prediction/**")])
        // The gateway waits for this client's receipt of every end of stream it forwards,
        // the scores' too: an app it waits for subscribes to all it forwards.
        .args(["--key", &format!("touchdown/{site}/score/**")])
        .arg("--schemas")
        .arg(root().join("schemas/wire"))
        .args(["--until-ends", "cv,gmr,gan,score", "--timeout", "150"])
        .args(["--token", &format!("touchdown/{site}/health/pyclient")])
        .args([
            "--linger-while",
            &format!("touchdown/{site}/health/gateway"),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stages = Vec::new();
    for id in [
        "gateway", "parquet", "score", "cv", "gmr", "gan", "window", "replay",
    ] {
        let mut cmd = Command::new(bin());
        cmd.args(["stage", id, "--pipeline", "pipelines/local.toml"])
            .args(["--set", &format!("site=\"{site}\"")])
            .args(["--set", &format!("parquet.dir=\"{}\"", data.display())])
            .args(["--set", "gateway.wait_for=[\"pyclient\"]"])
            .current_dir(root())
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(logs.join(format!("{id}.log"))).unwrap());
        if id == "gateway" {
            cmd.args(["--listen", &format!("tcp/127.0.0.1:{port}")]);
        } else {
            cmd.arg("--no-listen");
        }
        stages.push((id, Guard::spawn(&mut cmd)));
    }
    for (id, p) in stages.iter_mut().rev() {
        let st = p.wait_or(
            Duration::from_secs(150),
            &format!("stage {id} (logs in {})", logs.display()),
        );
        assert!(
            st.success(),
            "stage {id}: {st} (logs in {})",
            logs.display()
        );
    }
    let sub = sub.wait_with_output().unwrap();
    assert!(
        sub.status.success(),
        "python subscriber failed: {}",
        String::from_utf8_lossy(&sub.stderr)
    );
    let last: serde_json::Value = serde_json::from_str(
        String::from_utf8(sub.stdout)
            .unwrap()
            .lines()
            .last()
            .expect("a summary line"),
    )
    .unwrap();
    let predictions: Vec<Prediction> = read_table(&data).unwrap();
    assert!(predictions.len() > 1000);
    assert_eq!(
        last["predictions"].as_u64().unwrap() as usize,
        predictions.len(),
        "predictions the Python client decoded vs rows in Parquet"
    );
}
