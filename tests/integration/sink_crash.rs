//! A Parquet sink killed with SIGKILL at seeded random moments under load loses at most what
//! it had not yet flushed (`flush_every`): the real `touchdown` processes (a router, a
//! simulator at 1,000 positions a second, the victim sink, and a witness sink that is never
//! killed and so holds everything the source sent), the victim restarted after every kill
//! (it recovers its own journals), and both sinks' Parquet read back.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use touchdown::core::msg::{Position, now_ns};
use touchdown::formats::message_tables::read_table;

use crate::common::{Guard, bin, files_under, free_port, root, wait_until};

const KILLS: usize = 3;
const FLUSH_EVERY: f64 = 0.5;
/// Delivery from the source to the sink's table, on top of `flush_every`: the rows in its
/// queue when it is killed were received, and are lost with it.
const DELIVERY_MARGIN: f64 = 0.25;
const RUN: Duration = Duration::from_secs(120);

fn pipeline(dir: &Path, port: u16) -> std::path::PathBuf {
    let text = format!(
        r#"site = "crash{port}"
[bus]
mode = "client"
connect = ["tcp/127.0.0.1:{port}"]
listen = []

[[sources]]
id = "sim"
type = "simulate"
output = "position"
kind = "linear"
vehicles = 50      # 50 flights in the air, 20 fixes a second each
rate = 20
tick = 0.1
count = 800        # 16 s
seed = 14

[[sinks]]
id = "victim"
type = "parquet"
inputs = ["position"]
dir = "victim"
flush_every = {FLUSH_EVERY}

[[sinks]]
id = "witness"
type = "parquet"
inputs = ["position"]
dir = "witness"
"#
    );
    let path = dir.join("crash.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn stage(pipeline: &Path, id: &str, log: &Path) -> Guard {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .unwrap();
    Guard::spawn(
        Command::new(bin())
            .args(["stage", id, "--pipeline"])
            .arg(pipeline)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(log),
    )
}

fn journals(dir: &Path) -> usize {
    files_under(dir)
        .iter()
        .filter(|p| p.to_string_lossy().ends_with(".parquet.arrows"))
        .count()
}

fn rows(dir: &Path) -> BTreeMap<(String, u64), i64> {
    read_table::<Position>(dir)
        .unwrap()
        .into_iter()
        .map(|p| ((p.vehicle, p.seq), p.recv_ns))
        .collect()
}

#[test]
fn a_sink_killed_under_load_loses_only_what_it_had_not_flushed() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let port = free_port();
    let file = pipeline(dir, port);
    let logs = |name: &str| dir.join(format!("{name}.log"));
    let _router = Guard::spawn(
        Command::new(bin())
            .args(["router", "--listen", &format!("tcp/127.0.0.1:{port}")])
            .current_dir(root())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(logs("router")).unwrap()),
    );
    wait_until("the router", RUN, || {
        std::net::TcpStream::connect(("127.0.0.1", port)).is_ok()
    });
    let mut witness = stage(&file, "witness", &logs("witness"));
    let mut victim = stage(&file, "victim", &logs("victim"));
    let mut source = stage(&file, "sim", &logs("sim"));
    let victim_dir = dir.join("victim");

    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let mut kills = Vec::new();
    for _ in 0..KILLS {
        // Up and writing: its first journal of this run exists (its predecessor's leftovers
        // were recovered and removed before it took anything).
        wait_until("the victim's journal", RUN, || journals(&victim_dir) > 0);
        std::thread::sleep(Duration::from_secs_f64(rng.random_range(0.5..2.5)));
        let at = now_ns();
        let child = victim.0.as_mut().unwrap();
        child.kill().unwrap();
        child.wait().unwrap();
        victim.0 = None;
        kills.push(at);
        victim = stage(&file, "victim", &logs("victim"));
    }
    let st = source.wait_or(RUN, "the source");
    assert!(st.success(), "source failed: {st}");
    for (name, g) in [("victim", &mut victim), ("witness", &mut witness)] {
        let st = g.wait_or(RUN, name);
        assert!(st.success(), "{name} failed: {st}");
    }

    let sent = rows(&dir.join("witness"));
    assert_eq!(sent.len(), 800 * 20, "the witness holds everything sent");
    let kept = rows(&victim_dir);
    let hidden: Vec<_> = files_under(&victim_dir)
        .into_iter()
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        })
        .collect();
    assert!(hidden.is_empty(), "left behind: {hidden:?}");
    let extra: Vec<_> = kept.keys().filter(|k| !sent.contains_key(*k)).collect();
    assert!(extra.is_empty(), "rows never sent: {extra:?}");

    // Each missing row was either sent while the victim was down (after a kill, before the
    // restarted victim's first row) or in the last `flush_every` (+ delivery) before a kill.
    let first_after = |t: i64| {
        kept.values()
            .copied()
            .filter(|&r| r > t)
            .min()
            .unwrap_or(i64::MAX)
    };
    let mut lost_at_kill = vec![Vec::new(); KILLS];
    let mut while_down = [0usize; KILLS];
    let mut unexplained = BTreeSet::new();
    for (key, &recv) in sent.iter().filter(|(k, _)| !kept.contains_key(*k)) {
        let before = kills.iter().rposition(|&k| k < recv);
        if let Some(k) = before
            && recv < first_after(kills[k])
        {
            while_down[k] += 1;
            continue;
        }
        match kills.iter().position(|&k| k >= recv) {
            Some(k) => lost_at_kill[k].push((kills[k] - recv) as f64 / 1e9),
            None => {
                unexplained.insert(key.clone());
            }
        }
    }
    assert!(
        unexplained.is_empty(),
        "lost after the last restart: {unexplained:?}"
    );
    for (k, lost) in lost_at_kill.iter().enumerate() {
        let oldest = lost.iter().copied().fold(0.0, f64::max);
        println!(
            "kill {k}: {} rows lost of those received (the oldest {oldest:.3} s before the kill), {} sent while it was down",
            lost.len(),
            while_down[k]
        );
        assert!(
            oldest <= FLUSH_EVERY + DELIVERY_MARGIN,
            "kill {k} lost a row {oldest:.3} s old (flush_every = {FLUSH_EVERY} s)"
        );
    }
    println!(
        "{} of {} rows kept over {KILLS} kills",
        kept.len(),
        sent.len()
    );
}

/// What a new user does after a crash: the demo killed with SIGKILL leaves journals, and
/// `touchdown recover DIR` turns every complete batch in them into readable Parquet.
#[test]
fn recover_turns_a_killed_demos_journals_into_parquet() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let mut demo = Guard::spawn(
        Command::new(bin())
            .args(["run", "pipelines/demo.toml"])
            .args(["--set", "replay.speed=2", "--set", "bus.listen=[]"])
            .args(["--set", "parquet.flush_every=0.5"])
            .arg("--set")
            .arg(format!("parquet.dir=\"{}\"", out.display()))
            .current_dir(root())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(tmp.path().join("demo.log")).unwrap()),
    );
    let journaled = |dir: &Path| -> BTreeMap<std::path::PathBuf, usize> {
        files_under(dir)
            .into_iter()
            .filter(|p| p.to_string_lossy().ends_with(".parquet.arrows"))
            .filter_map(|p| {
                let rows = touchdown::formats::journal::read(&p).ok()?.rows();
                Some((p, rows))
            })
            .collect()
    };
    // Killed once a few thousand rows are journaled (the demo runs for about 40 s more).
    wait_until("journaled rows", RUN, || {
        journaled(&out).values().sum::<usize>() >= 3000
    });
    let child = demo.0.as_mut().unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
    demo.0 = None;
    let before = journaled(&out);
    let expected: usize = before.values().sum();
    assert!(
        files_under(&out)
            .iter()
            .all(|p| !p.to_string_lossy().ends_with(".parquet")),
        "no Parquet file yet (the default max_age is 300 s)"
    );

    let recovered = Command::new(bin())
        .arg("recover")
        .arg(&out)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(recovered.status.success(), "{recovered:?}");
    let said = String::from_utf8_lossy(&recovered.stdout);
    assert!(
        said.contains(&format!(
            "recovered {} files, {expected} rows",
            before.len()
        )),
        "{said}"
    );
    let left: Vec<_> = files_under(&out)
        .into_iter()
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        })
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");

    // The positions are each vehicle's first messages, in order: a prefix of what was sent.
    let positions = read_table::<Position>(&out).unwrap();
    assert!(!positions.is_empty());
    let mut by_stream: BTreeMap<(String, String), Vec<u64>> = BTreeMap::new();
    for p in positions {
        by_stream
            .entry((p.source, p.vehicle))
            .or_default()
            .push(p.seq);
    }
    for (stream, mut seqs) in by_stream {
        seqs.sort_unstable();
        let want: Vec<u64> = (0..seqs.len() as u64).collect();
        assert_eq!(seqs, want, "{stream:?}: not a prefix");
    }
    // A second run has nothing left to do.
    let again = Command::new(bin())
        .arg("recover")
        .arg(&out)
        .output()
        .unwrap();
    assert!(again.status.success());
    assert!(
        String::from_utf8_lossy(&again.stdout).contains("recovered 0 files, 0 rows"),
        "{again:?}"
    );
}
