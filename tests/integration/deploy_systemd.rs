//! The systemd units of `ops/systemd/` are valid units for this machine's systemd:
//! `systemd-analyze verify` of each, with instances (`@edge`, `@gan`) and with the binary
//! path pointed at the one under test (verify checks that `ExecStart` is executable). It
//! must print nothing: an unknown key is only a warning, and is a failure here.

use std::process::Command;

use crate::common::{bin, root};

#[test]
fn systemd_units_verify() {
    // ./ops/test installs Debian's systemd when it is missing: no silent skip here.
    let probe = Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .unwrap_or_else(|e| panic!("systemd-analyze cannot run ({e}): install Debian's systemd"));
    assert!(probe.status.success());
    let dir = tempfile::tempdir().unwrap();
    let units = [
        ("touchdown-router.service", "touchdown-router.service"),
        ("touchdown-host@.service", "touchdown-host@edge.service"),
        ("touchdown-stage@.service", "touchdown-stage@gan.service"),
    ];
    let mut paths = Vec::new();
    for (template, instance) in units {
        let text = std::fs::read_to_string(root().join("ops/systemd").join(template)).unwrap();
        assert!(
            text.contains("ExecStart=/usr/local/bin/touchdown "),
            "{template}: ExecStart must run /usr/local/bin/touchdown"
        );
        assert!(text.contains("Restart="), "{template}: no restart policy");
        let text = text.replace("/usr/local/bin/touchdown", &bin().display().to_string());
        let path = dir.path().join(instance);
        std::fs::write(&path, text).unwrap();
        paths.push(path);
    }
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .args(&paths)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stderr.trim().is_empty(),
        "systemd-analyze verify: {}\n{stderr}",
        out.status
    );
    // The check is not blind: a misspelt key is reported.
    let bad = dir.path().join("touchdown-bad.service");
    let text = std::fs::read_to_string(&paths[0])
        .unwrap()
        .replace("Restart=", "Restrat=");
    std::fs::write(&bad, text).unwrap();
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&bad)
        .output()
        .unwrap();
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("Unknown key"),
        "a misspelt key went unreported"
    );
}
