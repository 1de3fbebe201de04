//! The `mavlink` source against real peers: pymavlink aircraft over a real UDP socket into
//! Parquet (with bad input of every kind), the geodesy against pymap3d, pymavlink reading a
//! tlog `touchdown mavsim` wrote, and `pipelines/mavlink.toml` end to end with `touchdown mavsim`
//! while `touchdown watch --once` looks at it.

use crate::common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{Guard, bin, free_port, python, root, wait_until};
use touchdown::core::geodesy::Origin;
use touchdown::core::msg::Position;
use touchdown::formats::message_tables::read_table;

const ORIGIN: Origin = Origin {
    lat: 47.397742,
    lon: 8.545594,
    alt: 488.0,
};

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Starts `touchdown run` on `pipeline` with its log in `log`; returns once the source listens.
fn start(pipeline: &Path, log: &Path, extra: &[&str], summary: &Path) -> Guard {
    let g = Guard::spawn(
        Command::new(bin())
            .arg("run")
            .arg(pipeline)
            .args(extra)
            .arg("--summary-json")
            .arg(summary)
            .env("TOUCHDOWN_LOG", "info")
            .current_dir(root())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(log).unwrap()),
    );
    wait_until(
        "the mavlink source to listen",
        Duration::from_secs(60),
        || std::fs::read_to_string(log).is_ok_and(|s| s.contains("listening for MAVLink")),
    );
    g
}

fn summary_of(path: &Path, id: &str) -> serde_json::Value {
    let all: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    all.as_array()
        .unwrap()
        .iter()
        .find(|c| c["id"] == id)
        .unwrap_or_else(|| panic!("no {id} in {all}"))
        .clone()
}

/// Four pymavlink aircraft (MAVLink 1 and 2, local and global positions) plus garbage, bad CRCs,
/// truncated frames, unknown ids, a flood, a jump and a reboot: every good fix is in Parquet at
/// the wire's precision, every bad one counted by reason, and no aircraft loses a fix to another.
#[test]
fn pymavlink_aircraft_arrive_in_parquet_and_bad_input_is_counted() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_udp_port();
    let out = dir.path().join("data");
    let pipeline = dir.path().join("mav.toml");
    std::fs::write(
        &pipeline,
        format!(
            r#"site = "mavtest"
[bus]
listen = []
[[sources]]
id = "mav"
type = "mavlink"
output = "position"
url = "udpin:127.0.0.1:{port}"
origin = {{ lat = {}, lon = {}, alt = {} }}
idle_timeout = 2
max_rate = 100
max_speed = 30
[[sinks]]
id = "parquet"
type = "parquet"
inputs = ["position"]
dir = {:?}
"#,
            ORIGIN.lat,
            ORIGIN.lon,
            ORIGIN.alt,
            out.display().to_string()
        ),
    )
    .unwrap();
    let summary = dir.path().join("summary.json");
    let mut run = start(&pipeline, &dir.path().join("run.log"), &[], &summary);
    let sent = Command::new(python())
        .arg(root().join("tests/peers/mavlink_aircraft.py"))
        .args(["send", "--to", &format!("127.0.0.1:{port}")])
        .args([
            "--aircraft",
            "11:1:local",
            "12:2:global",
            "13:2:local",
            "14:1:global",
        ])
        .args(["--count", "40", "--rate", "40"])
        .args([
            "--garbage",
            "3",
            "--bad-crc",
            "2",
            "--truncated",
            "2",
            "--unknown",
            "4",
        ])
        .args(["--flood", "13", "--jump", "11", "--reboot", "12"])
        .output()
        .unwrap();
    assert!(
        sent.status.success(),
        "{}",
        String::from_utf8_lossy(&sent.stderr)
    );
    let st = run.wait(Duration::from_secs(60));
    assert!(st.success(), "touchdown run failed: {st}");

    let lines: Vec<serde_json::Value> = String::from_utf8(sent.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let fixes: Vec<&serde_json::Value> =
        lines.iter().filter(|l| l.get("sysid").is_some()).collect();
    assert_eq!(fixes.len(), 4 * 40 - 1, "the jump is not printed as a fix");
    let rows: Vec<Position> = read_table(&out).unwrap();
    let mut by: BTreeMap<(String, u32, i64), &Position> = BTreeMap::new();
    for r in rows.iter().filter(|r| !r.end_of_track) {
        by.insert((r.vehicle.clone(), r.track, r.t_ns), r);
    }
    let mut worst_global = 0.0f64;
    for f in &fixes {
        let vehicle = format!("sys{}", f["sysid"]);
        let t_ns = f["t_ms"].as_i64().unwrap() * 1_000_000;
        // Reboot: sys12's second half (its time starting again) is a new track.
        let track = u32::from(f["rebooted"] == true);
        let row = by
            .get(&(vehicle.clone(), track, t_ns))
            .unwrap_or_else(|| panic!("fix {f} not in Parquet"));
        let want = [
            f["x"].as_f64().unwrap(),
            f["y"].as_f64().unwrap(),
            f["z"].as_f64().unwrap(),
        ];
        let got = [row.x, row.y, row.z];
        for k in 0..3 {
            let d = (got[k] - want[k]).abs();
            if f["message"] == "local" {
                // The wire carries f32.
                assert_eq!(got[k], want[k] as f32 as f64, "{f} vs {row:?}");
            } else {
                // The wire's own values, converted by pymap3d and by us: the same to 1 mm.
                assert!(d < 1e-3, "{f} vs {row:?}: {d} m");
                worst_global = worst_global.max(d);
            }
        }
    }
    assert_eq!(fixes.iter().filter(|f| f["rebooted"] == true).count(), 20);
    println!(
        "GLOBAL_POSITION_INT: largest difference to pymap3d over the wire's values {worst_global:.2e} m"
    );
    let ended: Vec<&str> = rows
        .iter()
        .filter(|r| r.end_of_track)
        .map(|r| r.vehicle.as_str())
        .collect();
    assert_eq!(
        ended.len(),
        4,
        "one touchdown marker per aircraft: {ended:?}"
    );

    let mav = summary_of(&summary, "mav");
    let dropped = &mav["counters"]["dropped"];
    println!("mavlink source counters: {}", mav["counters"]);
    for (reason, n) in [
        ("garbage", 3),
        ("bad_crc", 2),
        ("truncated_frame", 2),
        ("unknown_message", 4),
        ("jump", 1),
    ] {
        assert_eq!(dropped[reason], n, "{reason}: {dropped}");
    }
    let limited = dropped["rate_limited"].as_u64().unwrap();
    let sys13 = rows
        .iter()
        .filter(|r| r.vehicle == "sys13" && !r.end_of_track)
        .count() as u64;
    assert!(
        limited >= 300,
        "a burst of 500 over a 100/s cap: {limited} limited"
    );
    assert_eq!(
        sys13,
        40 + 500 - limited,
        "every fix of the flooder not limited is kept"
    );
    assert_eq!(
        mav["counters"]["dropped_by_vehicle"]["sys13"]["rate_limited"],
        limited
    );
    assert_eq!(mav["counters"]["sent"].as_u64().unwrap(), rows.len() as u64);
}

/// Our WGS-84 → ENU (map_3d) agrees with pymap3d's geodetic2enu to 1 mm, over a vertiport
/// (±600 m, 0–150 m up) and out to 10 km.
#[test]
fn geodesy_agrees_with_pymap3d() {
    let mut points = Vec::new();
    for i in -6..=6 {
        for j in -6..=6 {
            for h in [0.0, 75.0, 150.0] {
                points.push([
                    ORIGIN.lat + i as f64 * 9e-4,
                    ORIGIN.lon + j as f64 * 1.3e-3,
                    ORIGIN.alt + h,
                ]);
            }
        }
    }
    for k in 0..36 {
        let a = (k as f64 * 10.0).to_radians();
        // ~10 km in every direction.
        points.push([
            ORIGIN.lat + 0.0899 * a.cos(),
            ORIGIN.lon + 0.1331 * a.sin(),
            ORIGIN.alt + 300.0,
        ]);
    }
    let query =
        serde_json::json!({"origin": [ORIGIN.lat, ORIGIN.lon, ORIGIN.alt], "points": points});
    let mut child = Command::new(python())
        .arg(root().join("tests/peers/mavlink_aircraft.py"))
        .arg("geodesy")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write;
    child
        .stdin
        .take()
        .unwrap()
        .write_all(query.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let theirs: Vec<[f64; 3]> = serde_json::from_slice(&out.stdout).unwrap();
    let (mut near, mut far) = (0.0f64, 0.0f64);
    let mut farthest = 0.0f64;
    for (p, t) in points.iter().zip(&theirs) {
        let ours = ORIGIN.enu(p[0], p[1], p[2]);
        let d = (0..3).map(|k| (ours[k] - t[k]).abs()).fold(0.0, f64::max);
        let r = (t[0] * t[0] + t[1] * t[1]).sqrt();
        farthest = farthest.max(r);
        if r < 1000.0 {
            near = near.max(d)
        } else {
            far = far.max(d)
        }
    }
    println!(
        "largest difference to pymap3d: {near:.2e} m within 1 km, {far:.2e} m out to {:.0} m",
        farthest
    );
    assert!(farthest > 9_500.0);
    assert!(near < 1e-3 && far < 1e-3, "{near} {far}");
}

/// `touchdown mavsim --tlog` writes what pymavlink's own log reader reads back: the same
/// frames, timestamps and positions.
#[test]
fn pymavlink_reads_the_tlog_mavsim_writes() {
    let dir = tempfile::tempdir().unwrap();
    let sink = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let tlog = dir.path().join("sim.tlog");
    let out = Command::new(bin())
        .args([
            "mavsim",
            "data/demo/flights.parquet",
            "--flights",
            "manual_0",
            "--speed",
            "0",
            "--mavlink",
            "1",
        ])
        .args(["--to", &sink.local_addr().unwrap().to_string()])
        .arg("--tlog")
        .arg(&tlog)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read = Command::new(python())
        .arg(root().join("tests/peers/mavlink_aircraft.py"))
        .arg("readtlog")
        .arg(&tlog)
        .output()
        .unwrap();
    assert!(
        read.status.success(),
        "{}",
        String::from_utf8_lossy(&read.stderr)
    );
    let theirs: Vec<serde_json::Value> = String::from_utf8(read.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let ours = touchdown::formats::mavlink_wire::read_tlog(&std::fs::read(&tlog).unwrap());
    assert_eq!(theirs.len(), ours.len());
    for (t, o) in theirs.iter().zip(&ours) {
        // pymavlink keeps the stamp as float seconds: equal to the µs within its precision.
        assert!(
            (t["time_us"].as_i64().unwrap() - o.time_us as i64).abs() <= 1,
            "{t} vs {}",
            o.time_us
        );
    }
    let flight = &touchdown::formats::flight_log::read_flights(
        &root().join("data/demo/flights.parquet"),
        &["manual_0".into()],
    )
    .unwrap()
    .flights[0];
    let positions: Vec<&serde_json::Value> = theirs
        .iter()
        .filter(|t| t["type"] == "LOCAL_POSITION_NED")
        .collect();
    assert_eq!(positions.len(), flight.samples.len());
    for (p, (t, s)) in positions.iter().zip(&flight.samples) {
        assert_eq!(p["t_ms"].as_f64().unwrap(), (t * 1000.0).round());
        assert_eq!(p["x"].as_f64().unwrap(), s[1] as f32 as f64, "north");
        assert_eq!(p["y"].as_f64().unwrap(), s[0] as f32 as f64, "east");
        assert_eq!(p["z"].as_f64().unwrap(), -s[2] as f32 as f64, "down");
    }
    assert_eq!(
        theirs
            .iter()
            .filter(|t| t["type"] == "EXTENDED_SYS_STATE")
            .count(),
        2
    );
}

/// The live demo: `pipelines/mavlink.toml` fed by `touchdown mavsim`, watched by `touchdown watch
/// --once` from another process, ends by itself with every position the source sent in Parquet
/// and every model's predictions reported.
#[test]
fn the_live_demo_runs_end_to_end_and_watch_sees_it() {
    let dir = tempfile::tempdir().unwrap();
    let udp = free_udp_port();
    let tcp = free_port();
    let out = dir.path().join("data");
    let summary = dir.path().join("summary.json");
    let site = format!("live{tcp}");
    let sets = [
        format!("mavlink.url=\"udpin:127.0.0.1:{udp}\""),
        format!("parquet.dir=\"{}\"", out.display()),
        format!("bus.listen=[\"tcp/127.0.0.1:{tcp}\"]"),
        format!("site=\"{site}\""),
        "mavlink.idle_timeout=3".into(),
        "mavlink.max_rate=1000".into(),
    ];
    let mut extra = Vec::new();
    for s in &sets {
        extra.push("--set");
        extra.push(s.as_str());
    }
    let mut run = start(
        &root().join("pipelines/mavlink.toml"),
        &dir.path().join("run.log"),
        &extra,
        &summary,
    );
    let mut sim = Guard::spawn(
        Command::new(bin())
            .args([
                "mavsim",
                "data/demo/flights.parquet",
                "--flights",
                "manual_0,manual_11",
                "--speed",
                "3",
            ])
            .args(["--to", &format!("127.0.0.1:{udp}")])
            .current_dir(root())
            .stdout(Stdio::piped()),
    );
    let watch = Command::new(bin())
        .args([
            "watch",
            "--site",
            &site,
            "--connect",
            &format!("tcp/127.0.0.1:{tcp}"),
        ])
        .args(["--once", "--format", "json", "--wait", "3"])
        .output()
        .unwrap();
    assert!(
        watch.status.success(),
        "{}",
        String::from_utf8_lossy(&watch.stderr)
    );
    let snap: serde_json::Value = serde_json::from_slice(&watch.stdout).unwrap();
    let vehicles: Vec<&str> = snap["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["vehicle"].as_str().unwrap())
        .collect();
    assert_eq!(vehicles, ["sys1", "sys2"], "{snap}");
    for v in snap["vehicles"].as_array().unwrap() {
        assert!(
            v["positions"].as_u64().unwrap() > 0 && v["rate_hz"].as_f64().unwrap() > 0.0,
            "{v}"
        );
        assert_eq!(v["source"], "mavlink");
        // The flights' stamps, cut to MAVLink's milliseconds, repeat: counted, and shown per vehicle.
        assert!(
            v["dropped"]["duplicate_time"].as_u64().unwrap_or(0) > 0,
            "{v}"
        );
        for m in ["cv", "gmr", "gan"] {
            assert!(
                v["predictions"][m]["count"].as_u64().unwrap_or(0) > 0,
                "no {m} predictions for {v}"
            );
        }
    }
    let components: Vec<&str> = snap["components"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["component"].as_str().unwrap())
        .collect();
    assert_eq!(
        components,
        [
            "accuracy",
            "cv",
            "error-cv",
            "error-gan",
            "error-gmr",
            "gan",
            "gmr",
            "mavlink",
            "parquet",
            "score",
            "surprise",
            "window"
        ],
        "{snap}"
    );

    assert!(sim.wait(Duration::from_secs(120)).success());
    let st = run.wait(Duration::from_secs(120));
    assert!(st.success(), "pipeline failed: {st}");
    let mav = summary_of(&summary, "mavlink");
    let rows: Vec<Position> = read_table(&out).unwrap();
    assert_eq!(mav["counters"]["sent"].as_u64().unwrap(), rows.len() as u64);
    assert_eq!(
        rows.iter().filter(|r| r.end_of_track).count(),
        2,
        "both flights touched down"
    );
    let report = touchdown::analysis::report::compute(&out, 0).unwrap();
    for m in ["cv", "gmr", "gan"] {
        let e = report
            .models
            .iter()
            .find(|x| x.model == m)
            .unwrap_or_else(|| panic!("no {m}"));
        assert!(e.evaluated > 100, "{m}: {} evaluated", e.evaluated);
    }
}

/// The README's live variant of the demo, its four commands exactly as written there: the
/// pipeline, `mavsim` of all six flights at real-time pace, `watch` refreshing in place (read
/// while it runs, then stopped), and the report once the run has ended by itself.
#[test]
fn the_readme_live_demo_commands_run_as_written() {
    let block = crate::common::doc_block("README.md", "live");
    let commands: Vec<&str> = block
        .lines()
        .map(|l| l.split(" #").next().unwrap_or(l).trim())
        .filter(|l| !l.is_empty())
        .collect();
    assert_eq!(
        commands,
        [
            "touchdown run pipelines/mavlink.toml",
            "touchdown mavsim data/demo/flights.parquet --to 127.0.0.1:14550",
            "touchdown watch pipelines/mavlink.toml",
            "touchdown report out/live",
        ],
        "the README's live block changed: this test runs each of its lines in order"
    );
    let args =
        |c: &str| -> Vec<String> { c.split_whitespace().skip(1).map(String::from).collect() };
    let _ = std::fs::remove_dir_all(root().join("out/live"));
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("run.log");
    let mut run = Guard::spawn(
        Command::new(bin())
            .args(args(commands[0]))
            .env("TOUCHDOWN_LOG", "info")
            .current_dir(root())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap()),
    );
    wait_until(
        "the mavlink source to listen",
        Duration::from_secs(60),
        || std::fs::read_to_string(&log).is_ok_and(|s| s.contains("listening for MAVLink")),
    );
    let mut sim = Guard::spawn(
        Command::new(bin())
            .args(args(commands[1]))
            .current_dir(root())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let screen = dir.path().join("watch.txt");
    let watch = Guard::spawn(
        Command::new(bin())
            .args(args(commands[2]))
            .current_dir(root())
            .stdout(std::fs::File::create(&screen).unwrap()),
    );
    wait_until(
        "watch to show the aircraft and the components",
        Duration::from_secs(60),
        || {
            std::fs::read_to_string(&screen).is_ok_and(|s| {
                (1..=6).all(|i| s.contains(&format!("sys{i} ")))
                    && s.contains("window")
                    && s.contains("gan=")
            })
        },
    );
    // Stage `accuracy` publishes every 5 s once predictions have been judged: watch shows each
    // model's live ADE, since the run started and over the last 10 minutes.
    wait_until(
        "watch to show each model's live accuracy",
        Duration::from_secs(60),
        || {
            std::fs::read_to_string(&screen).is_ok_and(|s| {
                ["cv", "gmr", "gan"].iter().all(|m| {
                    s.lines().any(|l| {
                        let mut w = l.split_whitespace();
                        w.next() == Some(m) && w.next() == Some("since_start")
                    })
                }) && s.contains("recent")
            })
        },
    );
    drop(watch);
    assert!(sim.wait(Duration::from_secs(300)).success());
    let st = run.wait(Duration::from_secs(120));
    assert!(st.success(), "pipeline failed: {st}");
    let report = Command::new(bin())
        .args(args(commands[3]))
        .current_dir(root())
        .output()
        .unwrap();
    assert!(
        report.status.success(),
        "{}",
        String::from_utf8_lossy(&report.stderr)
    );
    let text = String::from_utf8(report.stdout).unwrap();
    assert!(text.contains("| point | cv | gan | gmr |"), "{text}");
}
