//! Every shell block of README.md and docs/ is run by a test, or says why it cannot be, so the
//! commands a newcomer copies cannot drift from the code. The line before each ```sh block is
//! one of:
//! - `<!-- doc-test: NAME -->`: a test reads the block by `common::doc_block(DOC, NAME)` and runs
//!   it as written (checked: a test file names both the document and NAME);
//! - `<!-- runs-in: PATH -->`: each command of the block is a line of PATH (e.g. `.ci/run`);
//! - `<!-- not-run: REASON -->`: hardware, or hours of work; the reason is printed.
//!
//! Also here: the component table of docs/pipelines.md is checked against the registry, and
//! `./ops/install` (the README's way onto the PATH) is run into a scratch prefix.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::{bin, doc_block, root};

/// README.md and every docs/*.md, relative to the root.
fn documents() -> Vec<String> {
    let mut out = vec!["README.md".to_string()];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root().join("docs"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    docs.sort();
    out.extend(
        docs.iter()
            .map(|p| format!("docs/{}", p.file_name().unwrap().to_string_lossy())),
    );
    out
}

/// One ```sh block: its document, line, the marker line before it, and its text.
struct Block {
    doc: String,
    line: usize,
    marker: String,
    text: String,
}

fn sh_blocks(doc: &str) -> Vec<Block> {
    let text = std::fs::read_to_string(root().join(doc)).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        if lines[i] == "```sh" {
            let end = (i + 1..lines.len())
                .find(|&j| lines[j] == "```")
                .unwrap_or_else(|| panic!("{doc}:{}: a ```sh block that never ends", i + 1));
            out.push(Block {
                doc: doc.to_string(),
                line: i + 1,
                marker: if i > 0 {
                    lines[i - 1].to_string()
                } else {
                    String::new()
                },
                text: lines[i + 1..end].join("\n"),
            });
            i = end;
        }
        i += 1;
    }
    out
}

/// The test sources, each with its text.
fn test_sources() -> Vec<(PathBuf, String)> {
    let dir = root().join("tests/integration");
    let mut out: Vec<(PathBuf, String)> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "rs"))
        .map(|p| {
            let t = std::fs::read_to_string(&p).unwrap();
            (p, t)
        })
        .collect();
    out.sort();
    out
}

/// A block's commands: its lines without comments and blank lines.
fn commands(text: &str) -> Vec<String> {
    text.lines()
        .map(|l| match l.find(" #") {
            Some(i) => &l[..i],
            None if l.trim_start().starts_with('#') => "",
            None => l,
        })
        .map(|l| l.trim().to_string())
        .filter(|l| !l.is_empty())
        .collect()
}

/// What is wrong with one block's marker, if anything.
fn problem(b: &Block, tests: &[(PathBuf, String)]) -> Option<String> {
    let at = format!("{}:{}", b.doc, b.line);
    let inner = b
        .marker
        .strip_prefix("<!-- ")
        .and_then(|m| m.strip_suffix(" -->"));
    let Some((kind, arg)) = inner.and_then(|m| m.split_once(": ")) else {
        return Some(format!(
            "{at}: a ```sh block without a doc-test, runs-in or not-run marker before it"
        ));
    };
    match kind {
        "doc-test" => {
            let named = tests.iter().any(|(_, t)| {
                t.contains(&format!("\"{}\"", b.doc)) && t.contains(&format!("\"{arg}\""))
            });
            if !named {
                return Some(format!(
                    "{at}: doc-test {arg:?}, but no test names {:?} and {arg:?}",
                    b.doc
                ));
            }
            if doc_block(&b.doc, arg) != format!("{}\n", b.text) {
                return Some(format!("{at}: doc-test {arg:?} is not this block's name"));
            }
            None
        }
        "runs-in" => {
            let Ok(script) = std::fs::read_to_string(root().join(arg)) else {
                return Some(format!("{at}: runs-in {arg:?}, which does not exist"));
            };
            let lines: Vec<String> = script.lines().map(|l| l.trim().to_string()).collect();
            commands(&b.text)
                .into_iter()
                .find(|c| !lines.contains(c))
                .map(|c| format!("{at}: {c:?} is not a line of {arg}"))
        }
        "not-run" if !arg.trim().is_empty() => None,
        _ => Some(format!("{at}: unknown marker {:?}", b.marker)),
    }
}

#[test]
fn every_shell_block_of_the_docs_is_run_by_a_test_or_says_why_not() {
    let tests = test_sources();
    let mut problems = Vec::new();
    let (mut run, mut not_run) = (0, Vec::new());
    for doc in documents() {
        for b in sh_blocks(&doc) {
            match problem(&b, &tests) {
                Some(p) => problems.push(p),
                None if b.marker.starts_with("<!-- not-run: ") => {
                    not_run.push(format!("{}:{}: {}", b.doc, b.line, b.marker))
                }
                None => run += 1,
            }
        }
    }
    println!("{run} blocks run by tests; not run here:");
    for n in &not_run {
        println!("  {n}");
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    assert!(
        run >= 10,
        "only {run} blocks are run: did the parser stop finding them?"
    );
}

/// The checker itself refuses an unmarked block, a doc-test nobody runs, and a runs-in line
/// its script does not have.
#[test]
fn the_block_checker_refuses_what_is_not_run() {
    let block = |marker: &str, text: &str| Block {
        doc: "README.md".into(),
        line: 1,
        marker: marker.into(),
        text: text.into(),
    };
    let tests = test_sources();
    let unmarked = problem(&block("", "./ops/demo"), &tests).unwrap();
    assert!(unmarked.contains("without a doc-test"), "{unmarked}");
    let nobody = problem(&block("<!-- doc-test: no-such-block -->", "x"), &tests).unwrap();
    assert!(nobody.contains("no test names"), "{nobody}");
    let missing = problem(&block("<!-- runs-in: .ci/run -->", "./ops/nope"), &tests).unwrap();
    assert!(missing.contains("is not a line of .ci/run"), "{missing}");
    assert!(
        problem(
            &block("<!-- runs-in: .ci/run -->", "./ops/test   # all"),
            &tests
        )
        .is_none()
    );
    assert!(problem(&block("<!-- not-run: needs a drone -->", "x"), &tests).is_none());
}

/// The table of component types in docs/pipelines.md lists exactly the registered types, each
/// with its role.
#[test]
fn the_pipeline_reference_lists_every_registered_component() {
    use touchdown::component::spec::Registration;
    let text = std::fs::read_to_string(root().join("docs/pipelines.md")).unwrap();
    let documented: Vec<(String, String)> = text
        .lines()
        .filter_map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            let ty = cells.get(1)?.strip_prefix('`')?.strip_suffix('`')?;
            let role = *cells.get(2)?;
            ["source", "stage", "sink"]
                .contains(&role)
                .then(|| (ty.to_string(), role.to_string()))
        })
        .collect();
    let registries: [(&[Registration], &str); 3] = [
        (touchdown::sources::REGISTRY, "source"),
        (touchdown::stages::REGISTRY, "stage"),
        (touchdown::sinks::REGISTRY, "sink"),
    ];
    let mut registered: Vec<(String, String)> = registries
        .iter()
        .flat_map(|(r, role)| {
            r.iter()
                .map(|x| (x.type_name.to_string(), role.to_string()))
        })
        .collect();
    let mut documented_sorted = documented.clone();
    documented_sorted.sort();
    registered.sort();
    assert_eq!(
        documented_sorted, registered,
        "docs/pipelines.md's table vs the registries"
    );
}

/// The README's way onto the PATH (which `.ci/run` runs as written, release build and all), here
/// into a scratch prefix: the installed binary, run from
/// elsewhere, finds ONNX Runtime beside itself and builds the demo (GAN and discriminator
/// included). The binary under test stands in for the release build (the same code; a release
/// build here would double the suite's time).
#[test]
fn ops_install_puts_a_working_touchdown_on_the_path() {
    let prefix = tempfile::tempdir().unwrap();
    let st = Command::new(root().join("ops/install"))
        .arg(prefix.path())
        .env("TOUCHDOWN_INSTALL_BIN", bin())
        .env_remove("ORT_DYLIB_PATH")
        .current_dir(root())
        .status()
        .unwrap();
    assert!(st.success(), "./ops/install failed");
    let installed = prefix.path().join("bin/touchdown");
    assert!(installed.is_file(), "no {}", installed.display());
    let elsewhere = tempfile::tempdir().unwrap();
    let out = Command::new(&installed)
        .arg("check")
        .arg(root().join("pipelines/demo.toml"))
        .env_remove("ORT_DYLIB_PATH")
        .current_dir(elsewhere.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "installed touchdown check: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The same binary as the one under test, not a stale one found on the way.
    let version = |b: &Path| {
        String::from_utf8(Command::new(b).arg("--version").output().unwrap().stdout).unwrap()
    };
    assert_eq!(version(&installed), version(&bin()));
}

/// docs/bus.md's schema commands as written, in a copy of the checkout's `schemas/`: the check
/// passes on the committed files, the rewrite leaves them byte for byte, and a file changed by
/// hand is named by the check, which then fails.
#[test]
fn the_schema_commands_of_the_bus_doc_run_as_written() {
    let block = doc_block("docs/bus.md", "schemas");
    let copy = tempfile::tempdir().unwrap();
    let run = |line: &str| {
        let words: Vec<&str> = line.split('#').next().unwrap().split_whitespace().collect();
        assert_eq!(words[0], "touchdown", "{line}");
        Command::new(bin())
            .args(&words[1..])
            .current_dir(copy.path())
            .output()
            .unwrap()
    };
    let committed = root().join("schemas");
    let files = |d: &Path| -> Vec<(PathBuf, Vec<u8>)> {
        let mut out = Vec::new();
        for sub in ["parquet", "wire"] {
            for e in std::fs::read_dir(d.join(sub)).unwrap() {
                let p = e.unwrap().path();
                out.push((
                    p.strip_prefix(d).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
        out.sort();
        out
    };
    for (rel, bytes) in files(&committed) {
        let to = copy.path().join("schemas").join(rel);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::write(to, bytes).unwrap();
    }
    let lines: Vec<&str> = block.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 2, "{block}");
    for line in &lines {
        let out = run(line);
        assert!(
            out.status.success(),
            "{line}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    assert_eq!(files(&copy.path().join("schemas")), files(&committed));
    // Drift is found and named.
    let window = copy
        .path()
        .join("schemas/wire/touchdown.window.v2.schema.json");
    std::fs::write(&window, "{}\n").unwrap();
    let out = run(lines[0]);
    assert!(!out.status.success(), "the check passed on a changed file");
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("touchdown.window.v2.schema.json"), "{said}");
}
