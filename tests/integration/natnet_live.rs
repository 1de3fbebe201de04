//! The `natnet` source against NatNet frames packed by another implementation
//! (`tests/peers/natnet_sender.py`, checked datagram by datagram by OptiTrack's own Python
//! decoder, PyPI `natnetsdk`), through real UDP: unicast on loopback, and multicast inside a
//! network namespace (this machine's loopback has no multicast flag; a namespace's can have it
//! without touching the host). `pipelines/natnet.toml` runs end to end both times.

use crate::common;
use crate::common::{Netns, ip};

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{Guard, bin, free_port, python, root, wait_until};
use touchdown::core::msg::Position;
use touchdown::formats::message_tables::read_table;

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `prefix` runs a command inside a namespace (`ip netns exec NS`), or not (empty).
fn cmd(prefix: &[String], program: &Path) -> Command {
    match prefix.split_first() {
        None => Command::new(program),
        Some((first, rest)) => {
            let mut c = Command::new(first);
            c.args(rest).arg(program);
            c
        }
    }
}

fn run_natnet(prefix: &[String], dest: &str, sets: &[String]) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("data");
    let log = dir.path().join("run.log");
    let summary = dir.path().join("summary.json");
    let mut c = cmd(prefix, &bin());
    c.args(["run", "pipelines/natnet.toml"]);
    for s in sets.iter().cloned().chain([
        format!("parquet.dir=\"{}\"", out.display()),
        "natnet.idle_timeout=2".into(),
    ]) {
        c.args(["--set", &s]);
    }
    let mut run = Guard::spawn(
        c.arg("--summary-json")
            .arg(&summary)
            .env("TOUCHDOWN_LOG", "info")
            .current_dir(root())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap()),
    );
    wait_until(
        "the natnet source to listen",
        Duration::from_secs(60),
        || std::fs::read_to_string(&log).is_ok_and(|s| s.contains("listening for NatNet")),
    );
    let mut send = cmd(prefix, &python());
    send.arg(root().join("tests/peers/natnet_sender.py"))
        .args([
            "--dest",
            dest,
            "--frames",
            "300",
            "--rate",
            "100",
            "--self-check",
        ])
        .args([
            "--bodies",
            "1:0,1.5,0,7:2,1,-1",
            "--velocity",
            "1:0.5,0,0",
            "--velocity",
            "7:0,-0.2,0.3",
        ]);
    if dest.starts_with("239.") {
        send.args(["--multicast-ttl", "1"]);
    }
    let sent = send.output().unwrap();
    assert!(
        sent.status.success(),
        "{}",
        String::from_utf8_lossy(&sent.stderr)
    );
    let st = run.wait(Duration::from_secs(120));
    assert!(
        st.success(),
        "pipeline failed: {st}\n{}",
        std::fs::read_to_string(&log).unwrap_or_default()
    );

    let rows: Vec<Position> = read_table(&out).unwrap();
    let by: BTreeMap<(String, i64), &Position> = rows
        .iter()
        .map(|r| ((r.vehicle.clone(), r.t_ns), r))
        .collect();
    let lines: Vec<serde_json::Value> = String::from_utf8(sent.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 600);
    for l in &lines {
        // Body 1 is mapped to tello-a; body 7 is unmapped and generated.
        let vehicle = if l["id"] == 1 {
            "tello-a".to_string()
        } else {
            format!("body{}", l["id"])
        };
        let t_ns = (l["t"].as_f64().unwrap() * 1e9).round() as i64;
        let row = by
            .get(&(vehicle, t_ns))
            .unwrap_or_else(|| panic!("{l} not in Parquet"));
        let (x, y, z) = (
            l["x"].as_f64().unwrap(),
            l["y"].as_f64().unwrap(),
            l["z"].as_f64().unwrap(),
        );
        // Motive y-up to site ENU: east = x, north = -z, up = y; the wire's f32 exactly.
        assert_eq!((row.x, row.y, row.z), (x, -z, y), "{l} vs {row:?}");
    }
    assert_eq!(rows.len(), 600);
    let report = touchdown::analysis::report::compute(&out, 0).unwrap();
    for m in ["cv", "gmr", "gan"] {
        let e = report
            .models
            .iter()
            .find(|x| x.model == m)
            .unwrap_or_else(|| panic!("no {m}"));
        assert!(e.evaluated > 10, "{m}: {} evaluated", e.evaluated);
    }
}

#[test]
fn natnet_frames_from_another_implementation_arrive_over_unicast() {
    let port = free_udp_port();
    let tcp = free_port();
    run_natnet(
        &[],
        &format!("127.0.0.1:{port}"),
        &[
            format!("natnet.listen=\"127.0.0.1:{port}\""),
            "natnet.multicast=\"\"".into(),
            format!("bus.listen=[\"tcp/127.0.0.1:{tcp}\"]"),
        ],
    );
}

/// A network namespace of its own (loopback up, multicast on, 224.0.0.0/4 routed to it).
fn multicast_netns() -> Result<Netns, String> {
    let ns = Netns::make(format!("td-natnet-{}", std::process::id()))?;
    ip(&["-n", &ns.0, "link", "set", "lo", "multicast", "on"])?;
    ip(&["-n", &ns.0, "route", "add", "224.0.0.0/4", "dev", "lo"])?;
    Ok(ns)
}

#[test]
#[ignore = "needs root: network namespaces (./ops/test runs it when root)"]
fn natnet_frames_arrive_over_multicast_in_a_network_namespace() {
    let ns =
        multicast_netns().unwrap_or_else(|why| panic!("cannot make a network namespace: {why}"));
    let prefix: Vec<String> = ["ip", "netns", "exec", &ns.0]
        .iter()
        .map(|s| s.to_string())
        .collect();
    run_natnet(
        &prefix,
        "239.255.42.99:1511",
        &[
            "natnet.listen=\"0.0.0.0:1511\"".into(),
            "natnet.interface=\"127.0.0.1\"".into(),
            "bus.listen=[\"tcp/127.0.0.1:7447\"]".into(),
        ],
    );
}
