//! No application can hold the site: the demo, with an eclipse-zenoh Python application whose
//! callback never returns subscribed to its predictions, still ends by itself with every row
//! of a run without it, and the application got almost nothing (the rest dropped toward it).

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use touchdown::core::msg::{Position, Prediction, Score, Window};
use touchdown::formats::message_tables::read_table;

use crate::common::{Guard, bin, free_port, python, root, wait_until};

const RUN: Duration = Duration::from_secs(300);

fn demo(out: &Path, connect: Option<&str>) {
    let mut cmd = Command::new(bin());
    cmd.args(["run", "pipelines/demo.toml", "--no-listen"])
        .args([
            "--set",
            &format!("parquet.dir={:?}", out.display().to_string()),
        ])
        .current_dir(root())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(out.with_extension("log")).unwrap());
    if let Some(ep) = connect {
        cmd.args(["--connect", ep]);
    }
    let st = Guard::spawn(&mut cmd).wait_or(RUN, "the demo");
    let log = std::fs::read_to_string(out.with_extension("log")).unwrap_or_default();
    assert!(st.success(), "the demo failed: {st}\n{log}");
}

fn rows(out: &Path) -> BTreeMap<&'static str, usize> {
    BTreeMap::from([
        ("position", read_table::<Position>(out).unwrap().len()),
        ("window", read_table::<Window>(out).unwrap().len()),
        ("prediction", read_table::<Prediction>(out).unwrap().len()),
        ("score", read_table::<Score>(out).unwrap().len()),
    ])
}

#[test]
fn a_client_whose_callback_never_returns_cannot_hold_the_demo() {
    let tmp = tempfile::tempdir().unwrap();
    let alone = tmp.path().join("alone");
    demo(&alone, None);
    let expected = rows(&alone);

    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let (status, ready) = (tmp.path().join("client.json"), tmp.path().join("ready"));
    let _client = Guard::spawn(
        Command::new(python())
            .arg(root().join("tests/peers/zenoh_slow_client.py"))
            .args([
                "--listen",
                &ep,
                "--key",
                "touchdown/demo/prediction/**",
                "--stall",
            ])
            .arg("--status")
            .arg(&status)
            .arg("--ready-file")
            .arg(&ready)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(tmp.path().join("client.log")).unwrap()),
    );
    wait_until("the client's subscription", RUN, || ready.exists());
    let with = tmp.path().join("with-client");
    demo(&with, Some(&ep));
    assert_eq!(rows(&with), expected, "rows with a stuck client");
    let got: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&status).expect("the client got a sample"))
            .unwrap();
    let received = got["received"].as_u64().unwrap();
    assert!(received >= 1, "{got}");
    let predictions = expected["prediction"] as u64;
    assert!(
        received < predictions,
        "a stuck client was given {received} of {predictions}"
    );
    println!(
        "rows {expected:?}; the stuck client was given {received} of {predictions} predictions ({} dropped toward it)",
        predictions - received
    );
}

/// The README's benchmark command, as written but short: both cases keep the same rows (the
/// bench refuses to report otherwise), the stuck application is given almost nothing, and
/// every model's latency is figured.
#[test]
fn bench_slow_client_runs_as_the_readme_says() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("slow.json");
    let out = Command::new(bin())
        .args([
            "bench",
            "slow-client",
            "--cases",
            "none,stuck",
            "--speed",
            "8",
        ])
        .arg("--out")
        .arg(tmp.path().join("runs"))
        .arg("--json")
        .arg(&json)
        .current_dir(root())
        .env("TOUCHDOWN_PYTHON", python())
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let got: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let cases = got.as_array().expect("one result per case");
    assert_eq!(cases.len(), 2, "{got}");
    assert_eq!(cases[0]["rows"], cases[1]["rows"], "{got}");
    let predictions = cases[0]["rows"]["prediction"].as_u64().unwrap();
    let received = cases[1]["client_received"].as_u64().unwrap();
    assert!(
        received < predictions / 10,
        "stuck, given {received} of {predictions}"
    );
    for case in cases {
        let models: Vec<&str> = case["latency"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l["model"].as_str().unwrap())
            .collect();
        assert_eq!(models, ["cv", "gan", "gmr"], "{case}");
    }
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("| Stuck | gan |"), "{table}");
}
