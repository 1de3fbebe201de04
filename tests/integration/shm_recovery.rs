//! A stage SIGKILLed while it holds iceoryx2 ports leaves stale resources behind (its node, its
//! subscriber in the position service, its liveliness listener). The restarted stage removes
//! them at start-up through iceoryx2's dead-node API and logs which node (and pid) it cleaned;
//! the pipeline then runs to the end with every row.

use crate::common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{Guard, bin, root, wait_until};
use touchdown::core::msg::{Position, Window};
use touchdown::formats::message_tables::read_table;

fn stage(id: &str, site: &str, data: &Path, log: &Path) -> Guard {
    Guard::spawn(
        Command::new(bin())
            .args([
                "stage",
                id,
                "--pipeline",
                "pipelines/local.toml",
                "--no-listen",
            ])
            .args(["--set", &format!("site=\"{site}\"")])
            .args(["--set", &format!("parquet.dir=\"{}\"", data.display())])
            .current_dir(root())
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(log).unwrap()),
    )
}

fn read(log: &Path) -> String {
    std::fs::read_to_string(log).unwrap_or_default()
}

#[test]
fn a_restarted_stage_cleans_what_a_killed_one_left_and_the_pipeline_completes() {
    let out = tempfile::tempdir().unwrap();
    let data = out.path().join("data");
    let site = format!("kill{}", std::process::id());
    let logs = root().join("out/test-logs/shm-recovery").join(&site);
    std::fs::create_dir_all(&logs).unwrap();

    // The window stage subscribes to positions, announces itself and waits for its consumers.
    let first = logs.join("window-killed.log");
    let mut window = stage("window", &site, &data, &first);
    let killed = window.pid();
    wait_until(
        "the first window stage to wait for its consumers",
        Duration::from_secs(60),
        || read(&first).contains("waiting for consumers"),
    );
    let c = window.0.as_mut().unwrap();
    c.kill().unwrap();
    // Reaped: a zombie would still hold its lock and look alive to iceoryx2.
    c.wait().unwrap();
    window.0 = None;

    let second = logs.join("window.log");
    let mut procs = vec![("window", stage("window", &site, &data, &second))];
    wait_until(
        "the restarted window stage to start",
        Duration::from_secs(60),
        || read(&second).contains("waiting for consumers"),
    );
    let log = read(&second);
    let line = log
        .lines()
        .find(|l| l.contains("removed the stale iceoryx2 resources of a dead process"))
        .unwrap_or_else(|| panic!("no stale-resource removal logged:\n{log}"));
    assert!(
        line.contains(&format!("{site}/window (pid {killed})")),
        "the removal names another node: {line}"
    );
    eprintln!("{line}");

    for id in ["gateway", "parquet", "score", "cv", "gmr", "gan", "replay"] {
        procs.push((id, stage(id, &site, &data, &logs.join(format!("{id}.log")))));
    }
    for (id, p) in procs.iter_mut().rev() {
        let st = p.wait_or(
            Duration::from_secs(120),
            &format!("stage {id} (logs in {})", logs.display()),
        );
        assert!(
            st.success(),
            "stage {id}: {st} (logs in {})",
            logs.display()
        );
    }
    let one = tempfile::tempdir().unwrap();
    touchdown::runtime::run(&common::demo(one.path(), &[]), None).unwrap();
    let positions: Vec<Position> = read_table(&data).unwrap();
    let windows: Vec<Window> = read_table(&data).unwrap();
    let want_p: Vec<Position> = read_table(one.path()).unwrap();
    let want_w: Vec<Window> = read_table(one.path()).unwrap();
    assert_eq!(positions.len(), want_p.len());
    assert_eq!(windows.len(), want_w.len());
}
