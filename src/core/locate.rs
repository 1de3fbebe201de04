//! Finding the files `./ops/*` installs beside the checkout (ONNX Runtime's library, the Python
//! peers) at run time, from where the binary runs, not from where it was compiled: a binary
//! copied elsewhere still finds them under the current directory or above its own location.

use std::path::{Path, PathBuf};

/// The places a checkout-relative `path` is looked for, in order: under the current directory
/// and each of its parents, then beside the executable and each of its parents.
pub fn candidates(path: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut push_all = |start: Option<PathBuf>| {
        if let Some(start) = start {
            for dir in start.ancestors() {
                let p = dir.join(path);
                if !out.contains(&p) {
                    out.push(p);
                }
            }
        }
    };
    push_all(std::env::current_dir().ok());
    push_all(
        std::env::current_exe()
            .ok()
            .and_then(|e| e.parent().map(Path::to_path_buf)),
    );
    out
}

/// The first of [`candidates`] that exists, or every place that was tried.
pub fn find(path: &Path) -> Result<PathBuf, Vec<PathBuf>> {
    let all = candidates(path);
    match all.iter().find(|p| p.exists()) {
        Some(p) => Ok(p.clone()),
        None => Err(all),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_a_file_above_the_current_directory() {
        // The tests run in the checkout's root, which holds Cargo.toml.
        let found = find(Path::new("Cargo.toml")).expect("Cargo.toml");
        assert!(found.ends_with("Cargo.toml"));
        let missing = find(Path::new("no/such/file.txt")).unwrap_err();
        assert!(missing.len() >= 2, "{missing:?}");
    }
}
