//! Deployment across hosts, with the real parts: `touchdown router` on the repo's router
//! files, each host's share as its own `touchdown run --host` process (a zenoh client over
//! mutual TLS with a password), the eclipse-zenoh Python client as an application and as every
//! kind of intruder, and the Parquet files read back.
//!
//! The commands of docs/deployment.md run exactly as written (`<!-- doc-test: NAME -->` before
//! each block), in a copy of the files they need, with `touchdown` on the PATH and `ROUTER=127.0.0.1`.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::common::{Guard, bin, free_port, python, root, wait_until};

const RUN: Duration = Duration::from_secs(240);

/// The shell block after `<!-- doc-test: NAME -->` in docs/deployment.md.
fn deployment_block(name: &str) -> String {
    crate::common::doc_block("docs/deployment.md", name)
}

/// A site directory with what the README's commands read: the pipelines, the router files
/// and scripts, the demo's models and flights.
fn site_copy(dir: &Path) {
    let copy = |rel: &str| {
        let (from, to) = (root().join(rel), dir.join(rel));
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        let st = Command::new("cp")
            .args(["-r"])
            .arg(&from)
            .arg(&to)
            .status()
            .unwrap();
        assert!(st.success(), "cp {}", from.display());
    };
    for rel in [
        "pipelines/vertiport.toml",
        "pipelines/demo.toml",
        "ops/zenoh",
        "models/gmr-demo",
        "models/gan-demo",
        "data/demo/flights.parquet",
    ] {
        copy(rel);
    }
}

/// `bash -c BLOCK` in `dir`, as a newcomer's terminal: `touchdown` on the PATH, its own process
/// group (so background jobs are stopped with it), output into `log`.
fn terminal(dir: &Path, block: &str, log: &Path) -> Command {
    use std::os::unix::process::CommandExt;
    let path = format!(
        "{}:{}",
        bin().parent().unwrap().display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut c = Command::new("bash");
    c.args(["-euo", "pipefail", "-c", block])
        .current_dir(dir)
        .env("PATH", path)
        .env("ROUTER", "127.0.0.1")
        .stdout(std::fs::File::create(log).unwrap())
        .stderr(std::fs::File::create(log.with_extension("err")).unwrap())
        .process_group(0);
    c
}

fn tail(log: &Path) -> String {
    let mut s = std::fs::read_to_string(log).unwrap_or_default();
    s.push_str(&std::fs::read_to_string(log.with_extension("err")).unwrap_or_default());
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(30)..].join("\n")
}

/// Kills a terminal's whole process group when dropped (a router runs until stopped).
struct Group {
    guard: Guard,
    /// The group's id (its leader's pid), kept: the guard forgets the pid once it has exited.
    pgid: u32,
}

impl Group {
    fn spawn(cmd: &mut Command) -> Self {
        let guard = Guard::spawn(cmd);
        let pgid = guard.pid();
        assert!(pgid > 0);
        Self { guard, pgid }
    }
}

impl Drop for Group {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", "--", &format!("-{}", self.pgid)])
            .status();
    }
}

fn accepts(port: u16) -> bool {
    std::net::TcpStream::connect(("127.0.0.1", port)).is_ok()
}

/// Rows of one Parquet table of a sink's directory, through pyarrow (a real reader).
fn rows(dir: &Path, table: &str) -> u64 {
    let out = Command::new(python())
        .arg("-c")
        .arg(
            "import sys, pyarrow.dataset as ds; \
             print(ds.dataset(sys.argv[1], format='parquet', partitioning='hive').count_rows())",
        )
        .arg(dir.join(table))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().parse().unwrap()
}

/// The vehicles in the position table.
fn vehicles(dir: &Path) -> BTreeSet<String> {
    let out = Command::new(python())
        .arg("-c")
        .arg(
            "import sys, pyarrow.dataset as ds; \
             t = ds.dataset(sys.argv[1], format='parquet', partitioning='hive').to_table(columns=['vehicle']); \
             print('\\n'.join(sorted(set(t.column('vehicle').to_pylist()))))",
        )
        .arg(dir.join("position"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::to_string)
        .collect()
}

#[test]
fn readme_deployment_runs_as_written() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    site_copy(dir);
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).unwrap();

    let st = terminal(dir, &deployment_block("certs"), &logs.join("certs.log"))
        .status()
        .unwrap();
    assert!(st.success(), "{}", tail(&logs.join("certs.log")));
    let router = Group::spawn(&mut terminal(
        dir,
        &deployment_block("router"),
        &logs.join("router.log"),
    ));
    wait_until("the router's listeners", RUN, || {
        accepts(7447) && accepts(7448)
    });
    let mut hosts: Vec<(&str, Guard)> = ["storage", "edge", "pad"]
        .into_iter()
        .map(|h| {
            let log = logs.join(format!("{h}.log"));
            (
                h,
                Guard::spawn(&mut terminal(dir, &deployment_block(h), &log)),
            )
        })
        .collect();
    for (h, g) in &mut hosts {
        let st = g.wait_or(RUN, h);
        assert!(
            st.success(),
            "{h}: {st}\n{}",
            tail(&logs.join(format!("{h}.log")))
        );
    }
    drop(router);
    let report = Command::new("bash")
        .args(["-euo", "pipefail", "-c", &deployment_block("report")])
        .current_dir(dir)
        .env(
            "PATH",
            format!(
                "{}:{}",
                bin().parent().unwrap().display(),
                std::env::var("PATH").unwrap_or_default()
            ),
        )
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&report.stdout);
    assert!(
        report.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&report.stderr)
    );
    for model in ["cv", "gmr", "gan"] {
        assert!(text.contains(model), "report without {model}:\n{text}");
    }
    // Everything the pad sent is in the record: the demo's flights, every position.
    let out = dir.join("out/vertiport");
    assert_eq!(rows(&out, "position"), 28_690);
    assert_eq!(rows(&out, "window"), 2_342);
    assert_eq!(rows(&out, "prediction"), 3 * 2_342);
}

#[test]
fn readme_stages_through_a_router_run_as_written() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    site_copy(dir);
    let log = dir.join("stages.log");
    let mut g = Group::spawn(&mut terminal(dir, &deployment_block("stages"), &log));
    let st = g.guard.wait_or(RUN, "the README's stages block");
    assert!(st.success(), "{st}\n{}", tail(&log));
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.contains("gan") && text.contains("gmr"), "{text}");
    assert_eq!(rows(&dir.join("out/demo"), "position"), 28_690);
}

/// A probe of `tests/peers/zenoh_secure_probe.py`: its JSON line.
fn probe(args: &[&str]) -> serde_json::Value {
    let out = Command::new(python())
        .arg(root().join("tests/peers/zenoh_secure_probe.py"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "probe {args:?}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let line = String::from_utf8_lossy(&out.stdout);
    // The outcomes, for the record (`--nocapture`).
    eprintln!("probe {}: {}", args.join(" "), line.trim());
    serde_json::from_str(line.trim()).unwrap_or_else(|e| panic!("{e}: {line}"))
}

fn refused(v: &serde_json::Value) -> bool {
    v["reachable"] == true && v["opened"] == false
}

#[test]
fn a_secured_site_admits_its_own_and_refuses_everyone_else() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    site_copy(dir);
    let certs = |d: &Path, ca: &str| {
        let st = Command::new(dir.join("ops/zenoh/make-certs"))
            .arg(d)
            .stdout(Stdio::null())
            .status()
            .unwrap();
        assert!(st.success(), "make-certs {ca}");
    };
    certs(&dir.join("certs"), "site");
    let rogue = dir.join("rogue");
    certs(&rogue, "another CA");
    let (hosts_port, apps_port) = (free_port(), free_port());
    let hosts_ep = format!("tls/127.0.0.1:{hosts_port}");
    let apps_ep = format!("tls/127.0.0.1:{apps_port}");
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    let logged = |c: &mut Command, name: &str| {
        c.stdout(std::fs::File::create(logs.join(format!("{name}.log"))).unwrap())
            .stderr(std::fs::File::create(logs.join(format!("{name}.err"))).unwrap());
    };
    let mut router_cmd = Command::new(bin());
    router_cmd
        .args(["router", "--config", "ops/zenoh/router-secure.json5"])
        .args(["--listen", &hosts_ep])
        .args(["--listen", &format!("{apps_ep}#enable_mtls=false")])
        .current_dir(dir);
    logged(&mut router_cmd, "router");
    let _router = Guard::spawn(&mut router_cmd);
    wait_until("the router's listeners", RUN, || {
        accepts(hosts_port) && accepts(apps_port)
    });
    let host = |name: &str| {
        let mut c = Command::new(bin());
        c.args(["run", "pipelines/vertiport.toml", "--host", name])
            .args(["--router", &hosts_ep])
            .env(
                "ORT_DYLIB_PATH",
                std::env::var("ORT_DYLIB_PATH").unwrap_or_default(),
            )
            .current_dir(dir);
        logged(&mut c, name);
        Guard::spawn(&mut c)
    };
    let watch = |name: &str| -> serde_json::Value {
        let out = Command::new(bin())
            .args(["watch", "pipelines/vertiport.toml", "--as", "storage"])
            .args([
                "--connect",
                &hosts_ep,
                "--once",
                "--wait",
                "3",
                "--format",
                "json",
            ])
            .current_dir(dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "watch ({name}): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };

    let mut storage = host("storage");
    // The storage host alone: watch hears it, on its host, and names every other component.
    wait_until("parquet's stats", RUN, || {
        watch("storage only")["components"]
            .as_array()
            .is_some_and(|c| c.iter().any(|s| s["component"] == "parquet"))
    });
    let early = watch("storage only");
    let parquet = early["components"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["component"] == "parquet")
        .unwrap();
    assert_eq!(parquet["host"], "storage");
    let missing: BTreeSet<(String, String)> = early["missing"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            (
                m["component"].as_str().unwrap().to_string(),
                m["host"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    for (c, h) in [("replay", "pad"), ("window", "edge"), ("gan", "edge")] {
        assert!(missing.contains(&(c.into(), h.into())), "{missing:?}");
    }
    assert!(!missing.iter().any(|(c, _)| c == "parquet"), "{missing:?}");

    let mut edge = host("edge");
    wait_until("the edge host's stats", RUN, || {
        watch("storage and edge")["components"]
            .as_array()
            .is_some_and(|c| c.iter().filter(|s| s["host"] == "edge").count() == 5)
    });

    // Intruders, while the sink and the predictors are subscribed. None gets a session, or the
    // one that does (authenticated, not allowed) can put nothing that reaches the record.
    let ca = dir.join("certs/ca.pem");
    let ca = ca.to_str().unwrap();
    let file = |rel: &str| dir.join(rel).display().to_string();
    let none = probe(&[
        "--connect",
        &hosts_ep,
        "--ca",
        ca,
        "--as",
        "none",
        "--put",
        "touchdown/vertiport/@pipe/position/intruder",
        "--count",
        "50",
    ]);
    assert!(refused(&none), "no certificate: {none}");
    let foreign = probe(&[
        "--connect",
        &hosts_ep,
        "--ca",
        ca,
        "--as",
        "foreign",
        "--cert",
        &file("rogue/pad.pem"),
        "--key",
        &file("rogue/pad.key"),
        "--user",
        "pad",
        "--password-file",
        &file("certs/pad.password"),
        "--put",
        "touchdown/vertiport/@pipe/position/intruder",
        "--count",
        "50",
    ]);
    assert!(
        refused(&foreign),
        "a certificate from another CA: {foreign}"
    );
    let wrong = probe(&[
        "--connect",
        &apps_ep,
        "--ca",
        ca,
        "--as",
        "wrongpw",
        "--user",
        "app",
        "--password-file",
        &file("certs/app.password"),
        "--subscribe",
        "touchdown/vertiport/prediction/**",
        "--seconds",
        "1",
    ]);
    assert!(refused(&wrong), "a wrong password: {wrong}");
    let guest_put = probe(&[
        "--connect",
        &apps_ep,
        "--ca",
        ca,
        "--as",
        "user",
        "--user",
        "guest",
        "--password-file",
        &file("certs/guest.password"),
        "--put",
        "touchdown/vertiport/@pipe/position/intruder",
        "--count",
        "50",
        "--publisher",
    ]);
    assert_eq!(
        guest_put["opened"], true,
        "guest is authenticated: {guest_put}"
    );
    assert_eq!(guest_put["put"], 50, "{guest_put}");

    // The authorised application and the authenticated guest listen while the pad runs.
    let mut app = Command::new(python());
    app.arg(root().join("tests/peers/zenoh_subscriber.py"))
        .args([
            "--connect",
            &apps_ep,
            "--key",
            "touchdown/vertiport/prediction/**",
        ])
        .args([
            "--schemas",
            &root().join("schemas/wire").display().to_string(),
        ])
        .args([
            "--count",
            "50",
            "--timeout",
            "180",
            "--ca",
            ca,
            "--user",
            "app",
        ])
        .args(["--password-file", &file("certs/app.password")])
        .args(["--ready-file", &file("logs/app.ready")]);
    logged(&mut app, "app");
    let mut app = Guard::spawn(&mut app);
    // The pad starts once the application's subscription is declared (the router then tells
    // the edge host's publishers about it).
    wait_until("the application's subscription", RUN, || {
        dir.join("logs/app.ready").exists()
    });
    let guest_args = [
        "--connect",
        &apps_ep,
        "--ca",
        ca,
        "--as",
        "user",
        "--user",
        "guest",
        "--password-file",
        &file("certs/guest.password"),
        "--subscribe",
        "touchdown/vertiport/**",
        "--seconds",
        "20",
    ]
    .map(str::to_string);
    let guest_sub = std::thread::spawn(move || {
        let a: Vec<&str> = guest_args.iter().map(String::as_str).collect();
        probe(&a)
    });
    // The application may read the documented keys only: on the pipeline's lane it would
    // hold the site.
    let app_pipe_args = [
        "--connect",
        &apps_ep,
        "--ca",
        ca,
        "--as",
        "user",
        "--user",
        "app",
        "--password-file",
        &file("certs/app.password"),
        "--subscribe",
        "touchdown/vertiport/@pipe/prediction/**",
        "--seconds",
        "20",
    ]
    .map(str::to_string);
    let app_pipe = std::thread::spawn(move || {
        let a: Vec<&str> = app_pipe_args.iter().map(String::as_str).collect();
        // The Python wheel's TLS link has zenoh#2557's race: a connection it could not open
        // is tried again (what is checked is what an opened session hears).
        let mut got = probe(&a);
        for _ in 0..2 {
            if got["opened"] == true {
                break;
            }
            got = probe(&a);
        }
        got
    });
    let mut pad = host("pad");

    let st = app.wait_or(RUN, "the application");
    assert!(
        st.success(),
        "the authorised subscriber got no 50 predictions: {st}\n{}",
        tail(&logs.join("app.log"))
    );
    let predictions = std::fs::read_to_string(logs.join("app.log")).unwrap();
    assert!(predictions.lines().count() >= 50, "{predictions}");
    let guest_sub = guest_sub.join().unwrap();
    assert_eq!(guest_sub["opened"], true, "{guest_sub}");
    assert_eq!(
        guest_sub["received"], 0,
        "the guest heard the site: {guest_sub}"
    );
    let app_pipe = app_pipe.join().unwrap();
    assert_eq!(app_pipe["opened"], true, "{app_pipe}");
    assert_eq!(
        app_pipe["received"], 0,
        "the application heard the pipeline's lane: {app_pipe}"
    );
    for (name, g) in [
        ("pad", &mut pad),
        ("edge", &mut edge),
        ("storage", &mut storage),
    ] {
        let st = g.wait_or(RUN, name);
        assert!(
            st.success(),
            "{name}: {st}\n{}",
            tail(&logs.join(format!("{name}.log")))
        );
    }
    let out = dir.join("out/vertiport");
    assert_eq!(rows(&out, "position"), 28_690);
    let seen = vehicles(&out);
    assert!(
        !seen.contains("intruder"),
        "an intruder's position reached the record"
    );
    assert_eq!(seen.len(), 6, "{seen:?}");
}
