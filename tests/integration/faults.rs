//! Faults between hosts, with hosts made as network namespaces on this machine (`ip netns`,
//! veth pairs, addresses only inside them): the router in one, the source in a second, the
//! window and cv stages and the Parquet sink in a third, each component its own `touchdown
//! stage` process, a client of the router. While the demo's flights replay, the test kills
//! and restarts the cv stage, cuts the source's link for 3 s, and kills and restarts the router.
//! The pipeline recovers by itself, and what was lost is exactly what `touchdown report`
//! counts by sequence number.
//!
//! Needs root and `ip`: ignored by default with that reason; `./ops/test` runs it when root.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use touchdown::core::msg::{Position, Prediction, Window, now_ns};
use touchdown::formats::message_tables::read_table;

use crate::common::{Guard, Netns, bin, files_under, ip, root, wait_until};

const RUN: Duration = Duration::from_secs(240);
const ROUTER_TO_SOURCES: &str = "10.201.1.1";
const SOURCES: &str = "10.201.1.2";
const ROUTER_TO_STAGES: &str = "10.201.2.1";
const STAGES: &str = "10.201.2.2";

/// Three namespaces joined by two veth pairs; removed when dropped.
struct Net {
    router: String,
    sources: String,
    stages: String,
    /// The sources' end of their link to the router.
    source_link: String,
    _made: Vec<Netns>,
}

impl Net {
    fn make() -> Result<Net, String> {
        let tag = format!("{:x}", std::process::id() & 0xffff);
        let mut made = Vec::new();
        for role in ["router", "sources", "stages"] {
            made.push(Netns::make(format!("td-{role}-{tag}"))?);
        }
        let net = Net {
            router: made[0].0.clone(),
            sources: made[1].0.clone(),
            stages: made[2].0.clone(),
            source_link: format!("td{tag}s"),
            _made: made,
        };
        for (far_ns, far_if, near_if, router_ip, far_ip) in [
            (
                &net.sources,
                net.source_link.clone(),
                format!("td{tag}rs"),
                ROUTER_TO_SOURCES,
                SOURCES,
            ),
            (
                &net.stages,
                format!("td{tag}p"),
                format!("td{tag}rp"),
                ROUTER_TO_STAGES,
                STAGES,
            ),
        ] {
            ip(&[
                "link",
                "add",
                &near_if,
                "netns",
                &net.router,
                "type",
                "veth",
                "peer",
                "name",
                &far_if,
                "netns",
                far_ns,
            ])?;
            ip(&[
                "-n",
                &net.router,
                "addr",
                "add",
                &format!("{router_ip}/24"),
                "dev",
                &near_if,
            ])?;
            ip(&["-n", &net.router, "link", "set", &near_if, "up"])?;
            ip(&[
                "-n",
                far_ns,
                "addr",
                "add",
                &format!("{far_ip}/24"),
                "dev",
                &far_if,
            ])?;
            ip(&["-n", far_ns, "link", "set", &far_if, "up"])?;
        }
        Ok(net)
    }
}

fn pipeline(dir: &Path) -> PathBuf {
    let text = format!(
        r#"site = "faults"
[bus]
mode = "client"
listen = []
connect = ["tcp/{ROUTER_TO_STAGES}:7447"]

[[sources]]
id = "replay"
type = "replay"
output = "position"
path = {flights:?}
speed = 1          # every flight is in the air until 23 s, past the last fault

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

[[sinks]]
id = "parquet"
type = "parquet"
inputs = ["position", "window", "prediction/cv"]
dir = "out"
flush_every = 0.5
"#,
        flights = root()
            .join("data/demo/flights.parquet")
            .display()
            .to_string(),
    );
    let path = dir.join("faults.toml");
    std::fs::write(&path, text).unwrap();
    path
}

struct Site {
    dir: PathBuf,
    file: PathBuf,
}

impl Site {
    fn log(&self, name: &str) -> std::fs::File {
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join(format!("{name}.log")))
            .unwrap()
    }

    fn router(&self, net: &Net) -> Guard {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &net.router])
            .arg(bin())
            .args(["router", "--listen"])
            .arg(format!("tcp/{ROUTER_TO_SOURCES}:7447"))
            .arg("--listen")
            .arg(format!("tcp/{ROUTER_TO_STAGES}:7447"))
            .current_dir(root())
            .stdout(Stdio::null())
            .stderr(self.log("router"));
        Guard::spawn(&mut c)
    }

    fn stage(&self, ns: &str, id: &str, router: &str) -> Guard {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns])
            .arg(bin())
            .args(["stage", id, "--pipeline"])
            .arg(&self.file)
            .args(["--set", &format!("bus.connect=[\"tcp/{router}:7447\"]")])
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(self.log(id));
        Guard::spawn(&mut c)
    }
}

fn kill9(g: &mut Guard) {
    let c = g.0.as_mut().unwrap();
    c.kill().unwrap();
    c.wait().unwrap();
    g.0 = None;
}

/// Rows the sink has made durable so far (its journals and closed files), for waiting on.
fn journals(dir: &Path) -> usize {
    files_under(dir)
        .iter()
        .filter(|p| p.to_string_lossy().ends_with(".arrows"))
        .count()
}

/// The first stamp after `t` in `stamps` (sorted), and how long after `t` it came.
fn first_after(stamps: &[i64], t: i64) -> Option<f64> {
    let i = stamps.partition_point(|&s| s <= t);
    stamps.get(i).map(|&s| (s - t) as f64 / 1e9)
}

#[test]
#[ignore = "needs root: network namespaces (./ops/test runs it when root)"]
fn the_pipeline_recovers_from_a_killed_stage_a_cut_link_and_a_restarted_router() {
    let net = Net::make().unwrap_or_else(|why| panic!("cannot make a network namespace: {why}"));
    let tmp = tempfile::tempdir().unwrap();
    let site = Site {
        dir: tmp.path().to_path_buf(),
        file: pipeline(tmp.path()),
    };
    let out = tmp.path().join("out");
    let mut router = site.router(&net);
    let mut parquet = site.stage(&net.stages, "parquet", ROUTER_TO_STAGES);
    let mut cv = site.stage(&net.stages, "cv", ROUTER_TO_STAGES);
    let mut window = site.stage(&net.stages, "window", ROUTER_TO_STAGES);
    let mut replay = site.stage(&net.sources, "replay", ROUTER_TO_SOURCES);
    wait_until("the sink's first rows", RUN, || journals(&out) >= 3);

    // 1. The cv stage is killed and started again at once.
    std::thread::sleep(Duration::from_secs(1));
    let killed_cv = now_ns();
    kill9(&mut cv);
    cv = site.stage(&net.stages, "cv", ROUTER_TO_STAGES);

    // 2. The source's link to the router is cut for 3 s.
    std::thread::sleep(Duration::from_secs(3));
    let cut = now_ns();
    ip(&["-n", &net.sources, "link", "set", &net.source_link, "down"]).unwrap();
    std::thread::sleep(Duration::from_secs(3));
    ip(&["-n", &net.sources, "link", "set", &net.source_link, "up"]).unwrap();
    let restored = now_ns();

    // 3. The router is killed and started again at once.
    std::thread::sleep(Duration::from_secs(3));
    let router_killed = now_ns();
    kill9(&mut router);
    let started = Instant::now();
    router = site.router(&net);
    let restart_s = started.elapsed().as_secs_f64();

    for (name, g) in [
        ("replay", &mut replay),
        ("window", &mut window),
        ("cv", &mut cv),
        ("parquet", &mut parquet),
    ] {
        let st = g.wait_or(RUN, name);
        let log = std::fs::read_to_string(site.dir.join(format!("{name}.log"))).unwrap_or_default();
        let tail: String = log.lines().rev().take(15).collect::<Vec<_>>().join("\n");
        assert!(st.success(), "{name} failed: {st}\n{tail}");
    }
    drop(router);

    let positions: Vec<Position> = read_table(&out).unwrap();
    let windows: Vec<Window> = read_table(&out).unwrap();
    let predictions: Vec<Prediction> = read_table(&out).unwrap();
    let flights = touchdown::formats::flight_log::read_flights(
        &root().join("data/demo/flights.parquet"),
        &[],
    )
    .unwrap();
    let sent = flights.rows();

    // What the report counts by sequence number is exactly what never reached the sink.
    let report = Command::new(bin())
        .args(["report", "--format", "json"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        report.status.success(),
        "{}",
        String::from_utf8_lossy(&report.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&report.stdout).unwrap();
    let losses: BTreeMap<String, serde_json::Value> = report["losses"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| (l["table"].as_str().unwrap().to_string(), l.clone()))
        .collect();
    let missing = losses["position"]["missing"].as_u64().unwrap() as usize;
    let cv_model = report["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["model"] == "cv")
        .unwrap()
        .clone();

    // Recovery: when data flowed again after each fault, on the stages' host's clock.
    let mut predicted: Vec<i64> = predictions.iter().map(|p| p.predicted_ns).collect();
    predicted.sort_unstable();
    let mut created: Vec<i64> = windows.iter().map(|w| w.created_ns).collect();
    created.sort_unstable();
    let cv_back = first_after(&predicted, killed_cv).expect("cv predicted after its restart");
    let link_back = first_after(&created, restored).expect("windows after the link came back");
    let router_back =
        first_after(&created, router_killed).expect("windows after the router restarted");
    // Positions lost around each fault, by the recv_ns of the row before each gap.
    let mut by_stream: BTreeMap<(&str, &str), Vec<(i64, u64)>> = BTreeMap::new();
    for p in &positions {
        by_stream
            .entry((p.source.as_str(), p.vehicle.as_str()))
            .or_default()
            .push((p.recv_ns, p.seq));
    }
    let faults = [killed_cv, cut, router_killed];
    let mut lost = [0u64; 3];
    for rows in by_stream.values_mut() {
        rows.sort_unstable();
        for w in rows.windows(2) {
            let ((t, a), (_, b)) = (w[0], w[1]);
            if b > a + 1 {
                let k = faults
                    .iter()
                    .rposition(|&f| f <= t + 1_000_000_000)
                    .unwrap_or(0);
                lost[k] += b - a - 1;
            }
        }
    }
    println!(
        "sent {sent} positions, kept {}; lost by sequence gap: {} at the cv kill, {} at the cut, {} at the router restart (report: {missing})",
        positions.len(),
        lost[0],
        lost[1],
        lost[2]
    );
    println!(
        "cv killed: next prediction after {cv_back:.2} s, {} windows unanswered by cv; link cut 3 s: next window {link_back:.2} s after it came back; router killed and restarted (in {restart_s:.2} s): next window after {router_back:.2} s",
        cv_model["unanswered"]
    );
    println!("report losses: {}", report["losses"]);
    assert_eq!(
        sent - positions.len(),
        missing,
        "positions lost ({} sent, {} kept) against the report's count by sequence number",
        sent,
        positions.len()
    );
    assert_eq!(lost.iter().sum::<u64>() as usize, missing);
    assert!(
        positions.len() > sent / 2,
        "the pipeline did not recover: {} of {sent} positions",
        positions.len()
    );
}
