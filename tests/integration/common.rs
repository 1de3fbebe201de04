//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use touchdown::pipeline::{Override, Pipeline};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_touchdown"))
}

/// `cmd` with the environment a user's shell gives an ops script: without what cargo and nextest
/// set for the test itself. A `cargo build` in a script run from a test otherwise sees cargo's
/// and nextest's variables, finds the build dirty, rebuilds zenoh and touchdown and replaces the
/// binary the other tests run (seen: 131-165 s, then the next `./ops/test` rebuilt it back).
pub fn from_a_shell(cmd: &mut Command) -> &mut Command {
    for (k, _) in std::env::vars_os() {
        let k = k.to_string_lossy().into_owned();
        let cargo_own = k.starts_with("CARGO") && k != "CARGO_TARGET_DIR" && k != "CARGO_HOME";
        if cargo_own
            || k.starts_with("NEXTEST")
            || k.starts_with("RUSTUP_TOOLCHAIN")
            || k == "RUST_RECURSION_COUNT"
            || k == "LD_LIBRARY_PATH"
        {
            cmd.env_remove(&k);
        }
    }
    cmd
}

/// The shell block after `<!-- doc-test: NAME -->` in `doc` (README.md or docs/…, from the
/// checkout's root), which a test runs as written (`doc_blocks` checks every block is run,
/// or says why not).
/// Runs `touchdown ARGS…` in `dir` and returns what it printed; a failure panics with both
/// streams, naming the command.
pub fn touchdown_in<S: AsRef<std::ffi::OsStr>>(dir: &Path, args: &[S]) -> String {
    let out = Command::new(bin())
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    let said = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    let words: Vec<String> = args
        .iter()
        .map(|a| a.as_ref().to_string_lossy().into_owned())
        .collect();
    assert!(
        out.status.success(),
        "touchdown {}: {}{}",
        words.join(" "),
        said(&out.stdout),
        said(&out.stderr)
    );
    said(&out.stdout)
}

pub fn doc_block(doc: &str, name: &str) -> String {
    let text = std::fs::read_to_string(root().join(doc)).unwrap();
    let marker = format!("<!-- doc-test: {name} -->");
    let at = text
        .find(&marker)
        .unwrap_or_else(|| panic!("{doc} has no {marker}"));
    let rest = &text[at + marker.len()..];
    let start = rest.find("```sh\n").expect("a sh block after the marker") + 6;
    let end = rest[start..].find("```").expect("the block's end");
    rest[start..start + end].to_string()
}

/// The Python with the test peers installed (by ./ops/test). Never skips: a missing peer fails.
pub fn python() -> PathBuf {
    let p = std::env::var_os("TOUCHDOWN_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv/bin/python"));
    assert!(
        p.exists(),
        "{} missing: run ./ops/test, which installs the Python peers",
        p.display()
    );
    p
}

/// A TCP port free on 127.0.0.1 right now.
/// A loopback port free for TCP and UDP now, below the kernel's ephemeral range (32768–60999
/// here). A port the kernel picked for `bind(…:0)` is handed out again as the source port of
/// outgoing connections: seen twice in the suite, a stage's listener then failed with "Address
/// already in use" and its consumers waited 30 s for it.
pub fn free_port() -> u16 {
    use std::sync::atomic::{AtomicU16, Ordering};
    const LOW: u16 = 20_000;
    const SPAN: u16 = 12_000;
    // Each test process starts at its own place (by pid) and walks on.
    static NEXT: AtomicU16 = AtomicU16::new(0);
    let start = (std::process::id() % u32::from(SPAN)) as u16;
    for _ in 0..SPAN {
        let i = NEXT.fetch_add(1, Ordering::Relaxed);
        let port = LOW + (start.wrapping_add(i.wrapping_mul(7919))) % SPAN;
        let tcp = std::net::TcpListener::bind(("127.0.0.1", port));
        let udp = std::net::UdpSocket::bind(("127.0.0.1", port));
        if tcp.is_ok() && udp.is_ok() {
            return port;
        }
    }
    panic!("no free loopback port in {LOW}..{}", LOW + SPAN)
}

pub fn set(s: &str) -> Override {
    s.parse().unwrap()
}

/// The demo pipeline writing into `out`, not listening on any port.
pub fn demo(out: &Path, extra: &[&str]) -> Pipeline {
    let mut ov = vec![
        set(&format!("parquet.dir=\"{}\"", out.display())),
        set("bus.listen=[]"),
    ];
    ov.extend(extra.iter().map(|s| set(s)));
    Pipeline::load(&root().join("pipelines/demo.toml"), &ov).unwrap()
}

/// Kills the child when dropped, so a failing test leaves no process behind.
pub struct Guard(pub Option<Child>);

impl Guard {
    pub fn spawn(cmd: &mut Command) -> Self {
        Guard(Some(cmd.spawn().expect("spawn")))
    }
    pub fn pid(&self) -> u32 {
        self.0.as_ref().map(|c| c.id()).unwrap_or(0)
    }
    /// Waits for exit with a watchdog; panics (and kills) on timeout.
    pub fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        self.wait_or(timeout, "process")
    }
    /// As `wait`, naming `what` in the panic.
    pub fn wait_or(&mut self, timeout: Duration, what: &str) -> std::process::ExitStatus {
        let child = self.0.as_mut().unwrap();
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(st) = child.try_wait().unwrap() {
                self.0 = None;
                return st;
            }
            assert!(
                Instant::now() < deadline,
                "{what} (pid {}) did not exit within {timeout:?}",
                child.id()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    pub fn sigterm(&self) {
        let st = Command::new("kill")
            .args(["-TERM", &self.pid().to_string()])
            .status()
            .unwrap();
        assert!(st.success());
    }
}

impl Drop for Guard {
    /// A process still running when its test ends (a failure) gets SIGTERM first, so a stage
    /// logs its counters and what it was still waiting for, then SIGKILL after 5 s.
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = Command::new("kill")
                .args(["-TERM", &c.id().to_string()])
                .status();
            let deadline = Instant::now() + Duration::from_secs(5);
            while Instant::now() < deadline && matches!(c.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Waits until `cond` holds, checking every 20 ms; panics after `timeout` (a watchdog, not a
/// performance assertion).
pub fn wait_until(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !cond() {
        assert!(
            Instant::now() < deadline,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// All files under `dir`, recursively.
pub fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p)
            } else {
                out.push(p)
            }
        }
    }
    out.sort();
    out
}

/// Runs `ip ARGS`, its stderr as the error.
pub fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// A network namespace with its loopback up; deleted when dropped (with its ends of veth pairs).
pub struct Netns(pub String);

impl Netns {
    pub fn make(name: String) -> Result<Self, String> {
        ip(&["netns", "add", &name])?;
        let ns = Netns(name);
        ip(&["-n", &ns.0, "link", "set", "lo", "up"])?;
        Ok(ns)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = ip(&["netns", "del", &self.0]);
    }
}
