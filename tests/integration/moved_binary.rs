//! A binary copied away from the checkout finds what `./ops/*` installs from where it runs, not
//! from where it was compiled: `touchdown check` of the demo (which opens every ONNX model, so
//! it needs ONNX Runtime's library) passes from a folder whose `.tools/` is the checkout's, and
//! fails naming the places it looked from a folder without one.

use std::process::Command;

use crate::common::{bin, root};

#[test]
fn a_moved_binary_finds_onnx_runtime_from_where_it_runs() {
    let away = tempfile::tempdir().unwrap();
    let moved = away.path().join("touchdown");
    std::fs::copy(bin(), &moved).unwrap();
    let demo = root().join("pipelines/demo.toml");

    let site = tempfile::tempdir().unwrap();
    std::os::unix::fs::symlink(root().join(".tools"), site.path().join(".tools")).unwrap();
    let ok = Command::new(&moved)
        .arg("check")
        .arg(&demo)
        .current_dir(site.path())
        .env_remove("ORT_DYLIB_PATH")
        .output()
        .unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );

    let bare = tempfile::tempdir().unwrap();
    let no = Command::new(&moved)
        .arg("check")
        .arg(&demo)
        .current_dir(bare.path())
        .env_remove("ORT_DYLIB_PATH")
        .output()
        .unwrap();
    assert!(!no.status.success());
    let err = String::from_utf8_lossy(&no.stderr);
    assert!(
        err.contains("ONNX Runtime library not found")
            && err.contains(&bare.path().display().to_string()),
        "{err}"
    );
}
