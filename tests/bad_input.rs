//! Bad input: clear errors, or counted drops naming what was wrong, and no lost rows.

mod common;

use std::collections::HashMap;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{Guard, bin, free_port, root};
use touchdown::bus::Topic;
use touchdown::msg::{Message, Position, Window};
use touchdown::pipeline::Pipeline;
use touchdown::report::read_table;

fn pipeline_text(log: &std::path::Path, out: &std::path::Path) -> String {
    format!(
        r#"site = "bad"
[bus]
listen = []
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
[[sinks]]
id = "parquet"
type = "parquet"
inputs = ["position", "window"]
dir = "{}"
"#,
        log.display(),
        out.display()
    )
}

#[test]
fn malformed_rows_nan_out_of_order_and_duplicates_are_counted_and_good_rows_kept() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("flights.csv");
    let mut csv = String::from("flight_id,t,x,y,z\n");
    let mut good = 0;
    for i in 0..300 {
        let t = i as f64 * 0.01;
        csv += &format!("a,{t},{},{},1.0\n", t, -t);
        good += 1;
        match i {
            50 => csv += "a,not-a-number,0,0,0\n",   // malformed
            60 => csv += "a,0.61,1,2\n",             // malformed: 4 fields
            70 => csv += "a,0.705,NaN,0,0\n",        // non-finite
            80 => csv += "a,inf,0,0,0\n",            // non-finite time
            90 => csv += "a/b,0.905,0,0,0\n",        // invalid vehicle id
            100 => csv += "a,0.5,9,9,9\n",           // out of order (older than 1.00)
            110 => csv += &format!("a,{t},7,7,7\n"), // duplicate time
            _ => {}
        }
    }
    std::fs::write(&log, csv).unwrap();
    let out = dir.path().join("out");
    let p = Pipeline::parse(
        &pipeline_text(&log, &out),
        &dir.path().join("bad.toml"),
        &[],
    )
    .unwrap();
    let reports = touchdown::runtime::run(&p, None).unwrap();
    let by: HashMap<&str, _> = reports
        .iter()
        .map(|r| (r.id.as_str(), &r.counters))
        .collect();
    let drops = |id: &str, reason: &str| by[id].dropped.get(reason).copied().unwrap_or(0);
    assert_eq!(drops("replay", "malformed_row"), 2);
    assert_eq!(drops("replay", "non_finite"), 2);
    assert_eq!(drops("replay", "invalid_vehicle"), 1);
    assert_eq!(drops("window", "out_of_order"), 1);
    assert_eq!(drops("window", "duplicate_time"), 1);

    // Every readable row reached the position table (the window stage's drops are its own).
    let positions: Vec<Position> = read_table(&out).unwrap();
    assert_eq!(positions.len(), good + 2);
    assert_eq!(by["replay"].sent as usize, good + 2);
    // The drops did not disturb the track: 3 s at 0.1 s is 30 grid points, 21 windows.
    let windows: Vec<Window> = read_table(&out).unwrap();
    assert_eq!(windows.len(), 21);
    for w in &windows {
        for p in &w.points {
            assert!(
                (p[0] + p[1]).abs() < 1e-9,
                "a bad row leaked into a window: {w:?}"
            );
        }
    }
}

#[test]
fn an_unreadable_flight_log_fails_at_start_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("flights.csv");
    std::fs::write(&log, "id,time,x,y,z\na,0,0,0,0\n").unwrap();
    let p = Pipeline::parse(
        &pipeline_text(&log, &dir.path().join("out")),
        &dir.path().join("p.toml"),
        &[],
    )
    .unwrap();
    let e = touchdown::runtime::run(&p, None).unwrap_err().to_string();
    assert!(
        e.contains("replay") && e.contains("flights.csv") && e.contains("header"),
        "{e}"
    );
}

#[test]
fn check_reports_every_problem_with_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        r#"site = "s"
[[sources]]
id = "sim"
type = "simulate"
output = "position"
kind = "linear"

[[stages]]
id = "window"
type = "window"
input = "position"
output = "window"
dt = -1

[[stages]]
id = "cv"
type = "cv"
input = "windows"
output = "prediction/cv"

[[stages]]
id = "gmr"
type = "no-such-stage"
input = "window"
output = "prediction/gmr"

[[sinks]]
id = "parquet"
type = "parquet"
inputs = ["position", "prediction/cv"]
dir = "out"
compresion = "zstd"

[[sinks]]
id = "window"
type = "parquet"
inputs = ["window"]
dir = "out2"

[[stages]]
id = "gan"
type = "gan"
input = "window"
output = "prediction/gan"
model = "models/gan-demo"
noise = "sobol"
"#,
    )
    .unwrap();
    let out = Command::new(bin()).arg("check").arg(&bad).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let f = bad.display();
    for want in [
        format!("{f}:8:1: stages \"window\": dt = -1 must be > 0 seconds"),
        format!("{f}:15:1: stages \"cv\": `input`: invalid topic id \"windows\""),
        format!("{f}:21:1: stages[2]: \"gmr\" (type \"no-such-stage\"): unknown stage type"),
        format!("{f}:27:1: sinks[0]: \"parquet\" (type \"parquet\"): unknown field `compresion`"),
        format!("{f}:34:1: duplicate id \"window\" (first at line 8)"),
        format!(
            "{f}:40:1: stages[3]: \"gan\" (type \"gan\"): unknown variant `sobol`, expected `antithetic` or `lhs`"
        ),
    ] {
        assert!(err.contains(&want), "missing {want:?} in:\n{err}");
    }
    // A good file passes.
    let ok = Command::new(bin())
        .arg("check")
        .arg(root().join("pipelines/demo.toml"))
        .output()
        .unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
}

#[test]
fn malformed_frames_on_the_bus_are_counted_by_the_stage_that_reads_them() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("unused.csv");
    std::fs::write(&log, "flight_id,t,x,y,z\n").unwrap();
    let out = dir.path().join("out");
    let file = dir.path().join("p.toml");
    let port = free_port();
    let sink_port = free_port();
    std::fs::write(
        &file,
        pipeline_text(&log, &out).replace(
            "listen = []",
            &format!("listen = [\"tcp/127.0.0.1:{port}\"]"),
        ),
    )
    .unwrap();
    let summary = dir.path().join("window.json");
    let mut sink = Guard::spawn(
        Command::new(bin())
            .args(["stage", "parquet", "--pipeline"])
            .arg(&file)
            .args([
                "--listen",
                &format!("tcp/127.0.0.1:{sink_port}"),
                "--connect",
                &format!("tcp/127.0.0.1:{port}"),
            ])
            .stdout(Stdio::null()),
    );
    let mut window = Guard::spawn(
        Command::new(bin())
            .args(["stage", "window", "--pipeline"])
            .arg(&file)
            .arg("--summary-json")
            .arg(&summary)
            .stdout(Stdio::null()),
    );
    // This test plays the `replay` component by hand, with frames no real source would send.
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let mut cfg = touchdown::bus::BusConfig::default();
        cfg.listen.clear();
        // Peers do not route for each other: connect to both processes.
        cfg.connect = vec![
            format!("tcp/127.0.0.1:{port}"),
            format!("tcp/127.0.0.1:{sink_port}"),
        ];
        let session = touchdown::bus::zenoh::open(&cfg).await.unwrap();
        let ids = ["window".to_string(), "parquet".to_string()]
            .into_iter()
            .collect();
        touchdown::bus::zenoh::await_alive(&session, "bad", &ids, Duration::from_secs(30))
            .await
            .unwrap();
        touchdown::bus::zenoh::await_routes(
            &session,
            "bad",
            &Topic::Position,
            "replay",
            &ids,
            Duration::from_secs(30),
        )
        .await
        .unwrap();
        // Declared before the end of stream is sent, waited on before the session closes.
        let drain = touchdown::bus::zenoh::Drain::declare(&session, "bad", "replay", ids.clone())
            .await
            .unwrap();
        let session2 = session.clone();
        tokio::task::spawn_blocking(move || {
            let mut out =
                touchdown::bus::zenoh::Output::new::<Position>(session2, "bad", Topic::Position);
            out.put("a", b"{not json".to_vec()).unwrap();
            out.put("a", br#"{"site":"bad","vehicle":"a"}"#.to_vec())
                .unwrap();
            let mut pos = Position {
                site: "bad".into(),
                vehicle: "b".into(),
                source: "replay".into(),
                frame: "site-enu".into(),
                t_ns: 0,
                recv_ns: 0,
                seq: 0,
                x: 0.0,
                y: 0.0,
                z: 0.0,
            };
            out.put("a", pos.encode()).unwrap(); // key says a, payload says b
            pos.vehicle = "a".into();
            for i in 0..20 {
                pos.t_ns = i * 100_000_000;
                pos.seq = i as u64;
                out.put("a", pos.encode()).unwrap();
            }
            out.end("replay").unwrap();
        })
        .await
        .unwrap();
        assert!(drain.wait(Duration::from_secs(30)).await.is_empty());
        session.close().await.unwrap();
    });
    assert!(window.wait(Duration::from_secs(60)).success());
    assert!(sink.wait(Duration::from_secs(60)).success());
    let reports: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let dropped = &reports[0]["counters"]["dropped"];
    assert_eq!(dropped["malformed"], 2, "{dropped}");
    assert_eq!(dropped["vehicle_mismatch"], 1, "{dropped}");
    assert_eq!(reports[0]["counters"]["sent"], 11);
    // The sink stored the frames it could decode, and counted the rest.
    let positions: Vec<Position> = read_table(&out).unwrap();
    assert_eq!(positions.len(), 21);
}
