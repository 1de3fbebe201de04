//! `touchdown bench pipeline` as a user runs it: each run a `touchdown run` process, this build
//! beside another (`--against`, here the same binary under another name) and a variant of itself
//! (`--variant`, one setting more), sinks writing under `--out` relative to where it runs; the
//! figures are the run's own.

use std::io::Write;
use touchdown::core::msg::Window;
use touchdown::formats::message_tables::read_table;

use crate::common::{bin, touchdown_in};

#[test]
fn a_run_counts_its_positions_and_windows_and_writes_where_it_runs() {
    let dir = tempfile::tempdir().unwrap();
    let pipelines = dir.path().join("pipelines");
    std::fs::create_dir_all(&pipelines).unwrap();
    let mut log = std::fs::File::create(pipelines.join("two.csv")).unwrap();
    writeln!(log, "flight_id,t,x,y,z").unwrap();
    for i in 0..=40 {
        let t = i as f64 * 0.1;
        writeln!(log, "a,{t:.1},{t},0,1").unwrap();
        writeln!(log, "b,{t:.1},0,{t},1").unwrap();
    }
    drop(log);
    std::fs::write(
        pipelines.join("small.toml"),
        r#"site = "benchtest"
[bus]
listen = []
[[sources]]
id = "replay"
type = "replay"
output = "position"
path = "two.csv"
speed = 0
[[stages]]
id = "window"
type = "window"
input = "position"
output = "window"
dt = 0.1
[[stages]]
id = "cv"
type = "cv"
input = "window"
output = "prediction/cv"
[[sinks]]
id = "parquet"
type = "parquet"
inputs = ["window", "prediction/cv"]
dir = "../out/never"
"#,
    )
    .unwrap();
    let json = dir.path().join("runs.json");
    let said = touchdown_in(
        dir.path(),
        &[
            "bench",
            "pipeline",
            "pipelines/small.toml",
            "--repeat",
            "1",
            "--against",
            &format!("same={}", bin().display()),
            "--variant",
            "coarse=window.dt=0.2",
            "--json",
            &json.display().to_string(),
        ],
    );
    assert!(said.contains("windows/s ÷ this"), "{said}");
    let runs: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let runs = runs.as_array().unwrap();
    assert_eq!(runs.len(), 3);
    let windows = |build: &str| {
        runs.iter()
            .find(|r| r["build"] == build)
            .and_then(|r| r["windows"].as_u64())
            .unwrap()
    };
    // The variant's runs had its setting: a coarser window step, fewer windows of the same log.
    assert!(windows("coarse") < windows("this"), "{runs:?}");
    assert_eq!(windows("same"), windows("this"));
    for (r, build) in runs.iter().zip(["this", "coarse", "same"]) {
        assert_eq!(r["build"], build);
        assert_eq!(r["positions"], 82, "{r}");
        // The windows the run counted are the rows its sink kept, under out/ where it ran.
        let kept: Vec<Window> =
            read_table(&dir.path().join(format!("out/bench/{build}/run-0/parquet"))).unwrap();
        assert!(!kept.is_empty());
        assert_eq!(r["windows"].as_u64().unwrap(), kept.len() as u64, "{r}");
        assert!(r["cores"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["max_rss_mib"].as_f64().unwrap() > 1.0, "{r}");
    }
    assert!(!dir.path().join("out/never").exists());
    assert!(!pipelines.join("out").exists());
}
