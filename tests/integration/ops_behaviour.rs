//! The ops scripts the README shows, run exactly as it shows them. `./ops/behaviour DIR`
//! writes the demo's counters and report and `touchdown eval` of every shipped model on its
//! val file, the files a refactor's before and after are compared by; `./ops/local-demo` runs
//! the demo as one process per component over shared memory.

use std::process::Command;

use crate::common::{from_a_shell, root};

#[test]
fn the_behaviour_snapshot_runs_as_the_readme_shows_it() {
    let dir = tempfile::tempdir().unwrap();
    // As a user's shell runs it: its cargo build is then a no-op (common::from_a_shell).
    let out = from_a_shell(&mut Command::new("./ops/behaviour"))
        .arg(dir.path())
        .current_dir(root())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read = |f: &str| std::fs::read_to_string(dir.path().join(f)).unwrap_or_default();
    // Every demo component's counters, without the seconds column.
    let counters = read("demo.counters");
    for id in ["replay", "window", "cv", "gmr", "gan", "score", "parquet"] {
        assert!(
            counters.lines().any(|l| l.starts_with(&format!("{id} "))),
            "{id} missing in:\n{counters}"
        );
    }
    assert!(read("demo.report.md").contains("| ADE |"));
    // The paper's val files: 300 windows each, the real set's 310.
    for (set, n) in [("vertical", 300), ("linear", 300), ("real", 310)] {
        let md = read(&format!("eval-{set}.md"));
        assert!(
            md.contains(&format!("../shared/data/{set}/val.csv")),
            "{md}"
        );
        for model in ["cv", "gmr", "gan (mean of 20)"] {
            assert!(md.contains(model), "eval-{set}.md lacks {model}");
        }
        let json: serde_json::Value =
            serde_json::from_str(&read(&format!("eval-{set}.json"))).expect("eval JSON");
        assert_eq!(json["trajectories"], n, "eval-{set}.json");
    }
}

/// `./ops/local-demo`, run exactly as the README shows it: every component its own process over
/// shared memory, then the report of `out/local`, with every window predicted by every model.
#[test]
fn the_local_demo_runs_as_the_readme_shows_it() {
    let out = from_a_shell(&mut Command::new("./ops/local-demo"))
        .current_dir(root())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("| ADE |"), "{stdout}");
    assert!(
        stdout.contains("| predictions | 2342 | 2342 | 2342 |"),
        "{stdout}"
    );
    // Each stage says which links it took over shared memory.
    let log = std::fs::read_to_string(root().join("out/local-logs/score.log")).unwrap();
    assert!(
        log.contains("shared memory (iceoryx2) for the links local to this host"),
        "{log}"
    );
}
