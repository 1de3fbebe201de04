//! The layer rule, as a test: every `crate::`, `super::` and `touchdown::` path in `src/`
//! (inline ones included, comments excepted) may only reach its own layer or one below, and
//! no two files import each other in a circle.
//!
//! `TOUCHDOWN_LAYERS_SRC=DIR cargo nextest run layers` checks another tree (an older checkout,
//! to see the test fail there).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Top-level modules from the bottom up; a module may use those at its own index or below.
/// Modules that share a layer (sources, stages and sinks; analysis and tools) never use each
/// other.
const LAYERS: &[&[&str]] = &[
    &["core"],
    &["formats"],
    &["predict"],
    &["bus"],
    &["component"],
    &["sources", "stages", "sinks"],
    &["pipeline"],
    &["runtime"],
    // What runs on top of the runtime: analysis of recorded data, and the operators' tools.
    &["analysis", "tools"],
    // Benchmarks measure everything below them.
    &["bench"],
    // The binary: `main.rs` and `cli/`, which reach the library as `touchdown::`.
    &["cli", "main"],
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// All `.rs` files under `dir`, as paths relative to it.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p.strip_prefix(dir).map(Path::to_path_buf).unwrap_or(p));
            }
        }
    }
    out.sort();
    out
}

/// The module path of a file: `predict/gmr/model.rs` is `["predict", "gmr", "model"]`.
fn module_of(file: &Path) -> Vec<String> {
    let mut parts: Vec<String> = file
        .with_extension("")
        .iter()
        .map(|s| s.to_string_lossy().into_owned())
        .collect();
    if parts.last().is_some_and(|l| l == "mod" || l == "lib") {
        parts.pop();
    }
    parts
}

/// Every path in `text` that starts with `crate::`, `super::` or `touchdown::`, as the module
/// path it names (resolved against `module` for `super::`), outside comments.
fn paths_in(text: &str, module: &[String], is_mod_rs: bool) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    for line in text.lines() {
        let code = match line.find("//") {
            Some(i) => &line[..i],
            None => line,
        };
        let bytes = code.as_bytes();
        for start in ["crate::", "super::", "touchdown::"] {
            let mut from = 0;
            while let Some(i) = code[from..].find(start) {
                let at = from + i;
                from = at + start.len();
                // A whole word: not the tail of another identifier.
                if at > 0 && (bytes[at - 1].is_ascii_alphanumeric() || bytes[at - 1] == b'_') {
                    continue;
                }
                let rest = &code[at..];
                let path: Vec<&str> = rest
                    .split(|c: char| !(c.is_ascii_alphanumeric() || c == '_' || c == ':'))
                    .next()
                    .unwrap_or("")
                    .split("::")
                    .filter(|s| !s.is_empty())
                    .collect();
                let mut resolved: Vec<String> = match path.first() {
                    Some(&"crate") | Some(&"touchdown") => Vec::new(),
                    Some(&"super") => {
                        // `super` of a file `a/b.rs` is `a`; of `a/b/mod.rs` it is `a` too. Inside
                        // an inline `mod tests` the first `super` is the file itself.
                        let mut m = module.to_vec();
                        let inline = text.contains("mod tests") && !is_mod_rs;
                        let mut supers = path.iter().take_while(|s| **s == "super").count();
                        if inline && line.starts_with("    ") {
                            supers -= 1;
                        }
                        for _ in 0..supers {
                            m.pop();
                        }
                        m
                    }
                    _ => continue,
                };
                resolved.extend(
                    path.iter()
                        .skip_while(|s| matches!(**s, "crate" | "touchdown" | "super"))
                        .map(|s| s.to_string()),
                );
                out.push(resolved);
            }
        }
    }
    out
}

/// The child modules a file declares (`mod x;`) and then names as `x::…` outside comments.
fn children_used(text: &str) -> Vec<String> {
    let code: Vec<&str> = text
        .lines()
        .map(|l| l.find("//").map_or(l, |i| &l[..i]))
        .collect();
    let declared = code.iter().filter_map(|l| {
        let l = l.trim();
        let l = l
            .strip_prefix("pub(crate) ")
            .or_else(|| l.strip_prefix("pub "))
            .unwrap_or(l);
        l.strip_prefix("mod ")?.strip_suffix(';').map(str::trim)
    });
    declared
        .filter(|name| {
            let pat = format!("{name}::");
            code.iter().any(|l| {
                l.match_indices(&pat).any(|(i, _)| {
                    let before = l[..i].chars().next_back();
                    !before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':')
                })
            })
        })
        .map(str::to_string)
        .collect()
}

/// The longest prefix of `path` that is a file of the tree: the file a path reaches.
fn file_of(path: &[String], files: &BTreeMap<Vec<String>, PathBuf>) -> Option<Vec<String>> {
    (1..=path.len())
        .rev()
        .map(|n| path[..n].to_vec())
        .find(|p| files.contains_key(p))
}

/// Every breach of the layer rule in the tree at `src`, one message each.
pub(crate) fn violations(src: &Path) -> Vec<String> {
    let files: BTreeMap<Vec<String>, PathBuf> = rust_files(src)
        .into_iter()
        .map(|f| (module_of(&f), f))
        .collect();
    let mut out = Vec::new();
    let mut edges: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for (module, file) in &files {
        let Some(top) = module.first() else { continue };
        if top == "layers" {
            continue; // this checker, a test of the crate root
        }
        // A file in no layer is named, and its imports still count for the circles.
        let own = layer_of(top);
        if own.is_none() {
            out.push(format!(
                "{}: top-level module {top:?} is in no layer",
                file.display()
            ));
        }
        let text = std::fs::read_to_string(src.join(file)).unwrap_or_default();
        let is_mod_rs = file.file_name().is_some_and(|n| n == "mod.rs");
        for path in paths_in(&text, module, is_mod_rs) {
            let Some(target) = path.first() else { continue };
            if let Some(to) = file_of(&path, &files).filter(|t| t != module) {
                edges.entry(module.clone()).or_default().insert(to);
            }
            let (Some(own), Some(theirs)) = (own, layer_of(target)) else {
                continue; // no layer to compare (or a crate-root item)
            };
            if theirs > own {
                out.push(format!(
                    "{}: {} reaches up to {} (layer {theirs} > {own})",
                    file.display(),
                    top,
                    path.join("::")
                ));
            } else if theirs == own && target != top {
                out.push(format!(
                    "{}: {top} uses its sibling layer {}",
                    file.display(),
                    path.join("::")
                ));
            }
        }
        // A module also uses the children it names by relative path (`cv::CvConfig` in
        // `stages/mod.rs`): a registry depends on its entries.
        for child in children_used(&text) {
            let mut to = module.clone();
            to.push(child);
            if files.contains_key(&to) {
                edges.entry(module.clone()).or_default().insert(to);
            }
        }
    }
    out.extend(cycles(&edges, &files));
    out
}

/// Circles in the file graph, each named once by its files.
fn cycles(
    edges: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
    files: &BTreeMap<Vec<String>, PathBuf>,
) -> Vec<String> {
    // Tarjan's strongly connected components.
    struct State<'a> {
        edges: &'a BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
        index: BTreeMap<&'a Vec<String>, usize>,
        low: BTreeMap<&'a Vec<String>, usize>,
        stack: Vec<&'a Vec<String>>,
        on: BTreeSet<&'a Vec<String>>,
        found: Vec<Vec<&'a Vec<String>>>,
    }
    fn visit<'a>(s: &mut State<'a>, v: &'a Vec<String>) {
        let i = s.index.len();
        s.index.insert(v, i);
        s.low.insert(v, i);
        s.stack.push(v);
        s.on.insert(v);
        if let Some(next) = s.edges.get(v) {
            for w in next {
                if !s.index.contains_key(w) {
                    visit(s, w);
                    let lw = s.low[w];
                    let lv = s.low.get_mut(v).expect("visited");
                    *lv = (*lv).min(lw);
                } else if s.on.contains(w) {
                    let iw = s.index[w];
                    let lv = s.low.get_mut(v).expect("visited");
                    *lv = (*lv).min(iw);
                }
            }
        }
        if s.low[v] == s.index[v] {
            let mut scc = Vec::new();
            while let Some(w) = s.stack.pop() {
                s.on.remove(w);
                scc.push(w);
                if w == v {
                    break;
                }
            }
            if scc.len() > 1 {
                s.found.push(scc);
            }
        }
    }
    let mut s = State {
        edges,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        found: Vec::new(),
    };
    for v in edges.keys() {
        if !s.index.contains_key(v) {
            visit(&mut s, v);
        }
    }
    s.found
        .into_iter()
        .map(|scc| {
            let mut names: Vec<String> = scc
                .iter()
                .map(|m| {
                    files
                        .get(*m)
                        .map(|f| f.display().to_string())
                        .unwrap_or_default()
                })
                .collect();
            names.sort();
            format!(
                "import circle of {} files: {}",
                names.len(),
                names.join(", ")
            )
        })
        .collect()
}

#[test]
fn imports_only_go_down_and_form_no_circle() {
    let src = std::env::var_os("TOUCHDOWN_LAYERS_SRC")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    let v = violations(&src);
    assert!(
        v.is_empty(),
        "{} breach(es) of the layer rule in {}:\n{}",
        v.len(),
        src.display(),
        v.join("\n")
    );
}

#[test]
fn the_checker_sees_an_upward_path_and_a_circle() {
    let dir = tempfile::tempdir().expect("tempdir");
    let w = |p: &str, text: &str| {
        let f = dir.path().join(p);
        std::fs::create_dir_all(f.parent().expect("parent")).expect("mkdir");
        std::fs::write(f, text).expect("write");
    };
    w("core/mod.rs", "pub mod a;\npub mod b;\npub use b::g;\n");
    // An inline upward path, and a circle a -> b -> a inside one layer.
    w(
        "core/a.rs",
        "fn f() { crate::runtime::run(); crate::core::b::g(); }\n",
    );
    w(
        "core/b.rs",
        "use crate::core::a::f;\nuse super::X; // crate::offline::x in a comment is no import\n",
    );
    w("runtime/mod.rs", "pub fn run() {}\n");
    let v = violations(dir.path());
    assert_eq!(v.len(), 2, "{v:?}");
    assert!(
        v[0].contains("core/a.rs") && v[0].contains("runtime::run"),
        "{v:?}"
    );
    // a -> b -> a, and b -> core/mod.rs (super::X) -> b (the relative `b::g`).
    assert_eq!(
        v[1], "import circle of 3 files: core/a.rs, core/b.rs, core/mod.rs",
        "{v:?}"
    );
}
