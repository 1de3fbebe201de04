//! Bad input: clear errors, or counted drops naming what was wrong, and no lost rows.

use crate::common;

use std::collections::HashMap;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{Guard, bin, free_port, root};
use touchdown::bus::Topic;
use touchdown::core::msg::{Message, Position, Window};
use touchdown::formats::message_tables::read_table;
use touchdown::pipeline::Pipeline;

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
    let e = touchdown::runtime::run(&p, None).unwrap_err();
    let e = format!("{:#}", anyhow::Error::from(e));
    assert!(
        e.contains("replay") && e.contains("flights.csv") && e.contains("header"),
        "{e}"
    );
}

/// `touchdown check` builds every component, so it lists what `run` refuses before start (a
/// model of another dt than its window stage, a missing model, score's first input, an
/// unreadable log), each at its component's line, and writes nothing: the sink's directory is
/// not made.
#[test]
fn check_finds_what_run_refuses_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.toml");
    let out = dir.path().join("never-made");
    let models = root().join("models");
    std::fs::write(
        &file,
        format!(
            r#"site = "s"
[[sources]]
id = "replay"
type = "replay"
output = "position"
path = "no-such-log.csv"

[[stages]]
id = "window"
type = "window"
input = "position"
output = "window"
dt = 0.2

[[stages]]
id = "gmr"
type = "gmr"
input = "window"
output = "prediction/gmr"
model = "{m}/gmr-demo/gmr.json"

[[stages]]
id = "gan"
type = "gan"
input = "window"
output = "prediction/gan"
model = "{m}/no-such-gan"

[[stages]]
id = "score"
type = "score"
inputs = ["prediction/gmr", "window"]
output = "score"
model = "{m}/gan-demo"

[[sinks]]
id = "parquet"
type = "parquet"
inputs = ["position", "score"]
dir = "{o}"
"#,
            m = models.display(),
            o = out.display()
        ),
    )
    .unwrap();
    let got = Command::new(bin())
        .arg("check")
        .arg(&file)
        .output()
        .unwrap();
    assert!(!got.status.success());
    let err = String::from_utf8_lossy(&got.stderr);
    let f = file.display();
    for want in [
        format!("{f}:2:1: sources \"replay\": "),
        format!(
            "{f}:15:1: stages \"gmr\": model {}/gmr-demo/gmr.json has dt = 0.1 s but the window stage feeding this stage has dt = 0.2 s",
            models.display()
        ),
        format!("{f}:22:1: stages \"gan\": "),
        format!("{f}:29:1: stages \"score\": score needs \"window\" as its first input"),
    ] {
        assert!(err.contains(&want), "missing {want:?} in:\n{err}");
    }
    assert!(
        err.contains("no-such-log.csv") && err.contains("no-such-gan"),
        "{err}"
    );
    // Each cause once.
    assert_eq!(err.matches("has dt = 0.1 s").count(), 1, "{err}");
    assert!(err.contains("4 problem(s)"), "{err}");
    assert!(!out.exists(), "check made {}", out.display());

    // A file without components names itself.
    let empty = dir.path().join("empty.toml");
    std::fs::write(&empty, "site = \"s\"\n").unwrap();
    let got = Command::new(bin())
        .arg("check")
        .arg(&empty)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&got.stderr);
    assert!(
        err.contains(&format!("{}:1:1: no components", empty.display())),
        "{err}"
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
    // This test plays the `replay` component by hand, with frames no real source would send:
    // the malformed ones straight on its zenoh session, on the pipeline's lane, as any peer
    // could.
    {
        use touchdown::bus::Bus;
        use touchdown::bus::zenoh::{ZenohBus, encoding_of};
        use touchdown::core::msg::Outgoing;
        use zenoh::Wait;
        let mut cfg = touchdown::bus::BusConfig::default();
        cfg.listen.clear();
        // Peers do not route for each other: connect to both processes.
        cfg.connect = vec![
            format!("tcp/127.0.0.1:{port}"),
            format!("tcp/127.0.0.1:{sink_port}"),
        ];
        let bus = ZenohBus::open(&cfg, "bad").unwrap();
        let ids = ["window".to_string(), "parquet".to_string()]
            .into_iter()
            .collect();
        bus.await_alive(&ids, Duration::from_secs(30)).unwrap();
        bus.await_routes(&Topic::Position, "replay", &ids, Duration::from_secs(30))
            .unwrap();
        // Declared before the end of stream is sent, waited on before the session closes.
        let drain = bus.receipts("replay", ids.clone()).unwrap();
        let raw = |bytes: &[u8]| {
            bus.session()
                .put("touchdown/bad/@pipe/position/a", bytes.to_vec())
                .encoding(encoding_of::<Position>())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .unwrap()
        };
        raw(b"{not json");
        raw(br#"{"site":"bad","vehicle":"a"}"#);
        let mut pos = Position {
            site: "bad".into(),
            vehicle: "b".into(),
            source: "replay".into(),
            frame: "site-enu".into(),
            t_ns: 0,
            recv_ns: 0,
            seq: 0,
            track: 0,
            end_of_track: false,
            x: 0.0,
            y: 0.0,
            z: 0.0,
        };
        raw(&pos.encode()); // key says a, payload says b
        let mut out = bus.publisher(&Topic::Position).unwrap();
        pos.vehicle = "a".into();
        for i in 0..20 {
            pos.t_ns = i * 100_000_000;
            pos.seq = i as u64;
            out.put("a", Outgoing::Position(&pos)).unwrap();
        }
        out.end("replay").unwrap();
        assert!(drain.wait(Duration::from_secs(30)).is_empty());
        bus.close();
    }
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

/// `touchdown stage` checks the whole pipeline's wiring but builds only its own component: a
/// storage host runs the sink although the models of the other stages are not there. The sink
/// starts (its log says so), then ends cleanly on SIGTERM.
#[test]
fn a_stage_builds_only_its_own_component() {
    use std::io::{BufRead, BufReader};
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.toml");
    let port = free_port();
    std::fs::write(
        &file,
        format!(
            r#"site = "storage"
[bus]
listen = ["tcp/127.0.0.1:{port}"]
[[sources]]
id = "replay"
type = "replay"
output = "position"
path = "no-such-log.csv"
[[stages]]
id = "window"
type = "window"
input = "position"
output = "window"
dt = 0.1
[[stages]]
id = "gan"
type = "gan"
input = "window"
output = "prediction/gan"
model = "no-such-model"
[[sinks]]
id = "parquet"
type = "parquet"
inputs = ["position", "prediction/gan"]
dir = "out"
"#
        ),
    )
    .unwrap();
    let mut sink = Guard::spawn(
        Command::new(bin())
            .args(["stage", "parquet", "--pipeline"])
            .arg(&file)
            .env("TOUCHDOWN_LOG", "info")
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let stderr = sink
        .0
        .as_mut()
        .and_then(|c| c.stderr.take())
        .expect("stderr");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let started = loop {
        match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(l) if l.contains("started") => break true,
            Ok(l) => assert!(!l.contains("cannot start"), "{l}"),
            Err(_) => break false,
        }
    };
    assert!(started, "the sink did not start");
    sink.sigterm();
    assert!(sink.wait(Duration::from_secs(60)).success());
    // The whole pipeline's wiring is still checked: a stage of a miswired file fails at once.
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        std::fs::read_to_string(&file)
            .unwrap()
            .replace("\"prediction/gan\"]", "\"prediction/nobody\"]"),
    )
    .unwrap();
    let out = Command::new(bin())
        .args(["stage", "parquet", "--pipeline"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("prediction/nobody has no producer"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// One error of each kind, as the user's terminal shows it, naming what was asked and why it
/// failed: a pipeline problem at its place, a component that cannot build, a bus that cannot
/// open, and a component whose socket is taken.
#[test]
fn each_kind_of_error_reaches_the_terminal_naming_what_and_why() {
    let dir = tempfile::tempdir().unwrap();
    let run = |text: String, verb: &str| {
        let file = dir.path().join(format!("{verb}-{}.toml", text.len()));
        std::fs::write(&file, text).unwrap();
        let out = Command::new(bin())
            .arg(verb)
            .arg(&file)
            .env("TOUCHDOWN_LOG", "error")
            .output()
            .unwrap();
        assert!(!out.status.success(), "{verb} {} succeeded", file.display());
        (file, String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let out = dir.path().join("never");
    let log = root().join("data/demo/flights.parquet");
    let base = pipeline_text(&log, &out);

    // A pipeline problem, at its file:line:col: an input listed twice.
    let twice = base.replace(
        r#"inputs = ["position", "window"]"#,
        r#"inputs = ["position", "window", "position"]"#,
    );
    let (file, err) = run(twice, "check");
    let line = base.lines().position(|l| l == "[[sinks]]").unwrap() + 1;
    let want = format!(
        "{}:{line}:1: sinks \"parquet\": input position is listed twice",
        file.display()
    );
    assert!(err.contains(&want), "missing {want:?} in:\n{err}");

    // A component that cannot build: the file it could not read, and the system's reason.
    let missing = base.replace(&log.display().to_string(), "/no/such/flights.csv");
    let (_, err) = run(missing, "run");
    assert!(
        err.contains("/no/such/flights.csv") && err.contains("No such file"),
        "{err}"
    );

    // A bus that cannot open: the endpoint asked for, and zenoh's reason.
    let port = free_port();
    let taken = std::net::TcpListener::bind(("127.0.0.1", port)).unwrap();
    let bus = base.replace(
        "listen = []",
        &format!("listen = [\"tcp/127.0.0.1:{port}\"]"),
    );
    let (_, err) = run(bus, "run");
    assert!(
        err.contains("cannot open zenoh session") && err.contains(&port.to_string()),
        "{err}"
    );
    drop(taken);

    // A socket taken: what was asked of which address, and the system's answer.
    let udp = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = udp.local_addr().unwrap();
    let mavlink = base.replace(
        &format!(
            "type = \"replay\"\noutput = \"position\"\npath = \"{}\"\nspeed = 0",
            log.display()
        ),
        &format!(
            "type = \"mavlink\"\noutput = \"position\"\nurl = \"udpin:{addr}\"\nprefer = [\"LOCAL_POSITION_NED\"]"
        ),
    );
    assert!(mavlink.contains("mavlink"), "{mavlink}");
    let (_, err) = run(mavlink, "run");
    assert!(
        err.contains(&format!("cannot bind udp {addr}: ")) && err.contains("in use"),
        "{err}"
    );
}
