//! The files of `schemas/`, generated from the message declarations: `parquet/<table>.v<N>.json`
//! from each table's Arrow schema, `wire/<id>.schema.json` from each message type's JSON Schema.
//! `touchdown schemas DIR` writes them; `--check` (and a test) says which committed file
//! differs from what the code declares.

use std::path::{Path, PathBuf};

use thiserror::Error;

use super::message_tables::schema_json;
use crate::core::msg::{EndOfStream, Message, Probe, Stats, with_data_kinds};
use crate::core::table::Row;

/// One generated file: its path under `schemas/` and its text.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaFile {
    pub path: PathBuf,
    pub text: String,
}

#[derive(Debug, Error)]
pub enum SchemaError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

fn pretty(v: &serde_json::Value) -> String {
    // A Value always serialises.
    serde_json::to_string_pretty(v).unwrap_or_default() + "\n"
}

fn parquet<R: Row>() -> SchemaFile {
    let v = serde_json::json!({
        "table": R::TABLE,
        "version": R::VERSION,
        "partitioning": "date=YYYY-MM-DD (UTC, from the row's wall-clock time)",
        "columns": schema_json(&R::schema()),
    });
    SchemaFile {
        path: Path::new("parquet").join(format!("{}.v{}.json", R::TABLE, R::VERSION)),
        text: pretty(&v),
    }
}

fn wire<M: Message>() -> SchemaFile {
    SchemaFile {
        path: Path::new("wire").join(format!("{}.schema.json", M::SCHEMA)),
        text: pretty(&M::wire_schema()),
    }
}

macro_rules! data_files {
    ($($kind:ident),* $(,)?) => {
        vec![$(
            parquet::<$crate::core::msg::$kind>(),
            wire::<$crate::core::msg::$kind>(),
        )*]
    };
}

/// Every file of `schemas/`, as the code declares it: each data kind's table and wire schema,
/// and the control messages' wire schemas.
pub fn generated() -> Vec<SchemaFile> {
    let mut files: Vec<SchemaFile> = with_data_kinds!(data_files);
    files.extend([wire::<EndOfStream>(), wire::<Probe>(), wire::<Stats>()]);
    files
}

/// Writes every generated file under `dir`; returns how many.
pub fn write(dir: &Path) -> Result<usize, SchemaError> {
    let files = generated();
    for f in &files {
        let path = dir.join(&f.path);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(|source| SchemaError::Io {
                path: parent.to_path_buf(),
                source,
            })?;
        }
        std::fs::write(&path, &f.text).map_err(|source| SchemaError::Io { path, source })?;
    }
    Ok(files.len())
}

/// How a directory differs from the generated files.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct Drift {
    /// Generated, and missing or different on disk.
    pub differ: Vec<PathBuf>,
    /// On disk (`*.json` under `parquet/` and `wire/`), and not generated.
    pub extra: Vec<PathBuf>,
}

impl Drift {
    pub fn is_empty(&self) -> bool {
        self.differ.is_empty() && self.extra.is_empty()
    }
}

/// Compares `dir` with the generated files.
pub fn check(dir: &Path) -> Result<Drift, SchemaError> {
    let files = generated();
    let mut drift = Drift::default();
    for f in &files {
        let on_disk = std::fs::read_to_string(dir.join(&f.path)).ok();
        if on_disk.as_deref() != Some(f.text.as_str()) {
            drift.differ.push(f.path.clone());
        }
    }
    for sub in ["parquet", "wire"] {
        let d = dir.join(sub);
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd {
            let e = e.map_err(|source| SchemaError::Io {
                path: d.clone(),
                source,
            })?;
            let rel = Path::new(sub).join(e.file_name());
            if rel.extension().is_some_and(|x| x == "json") && !files.iter().any(|f| f.path == rel)
            {
                drift.extra.push(rel);
            }
        }
    }
    drift.extra.sort();
    Ok(drift)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::msg::Window;

    fn committed() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas")
    }

    #[test]
    fn the_committed_schemas_are_the_generated_ones() {
        let drift = check(&committed()).unwrap();
        assert!(
            drift.is_empty(),
            "schemas/ differs from the code: {drift:?} (`touchdown schemas schemas` rewrites it)"
        );
    }

    /// The check sees a changed file and a file the code does not make.
    #[test]
    fn a_changed_or_stray_file_is_found() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(write(dir.path()).unwrap(), generated().len());
        assert!(check(dir.path()).unwrap().is_empty());
        let window = Path::new("parquet").join("window.v2.json");
        std::fs::write(dir.path().join(&window), "{}\n").unwrap();
        std::fs::write(dir.path().join("wire/touchdown.old.v0.schema.json"), "{}\n").unwrap();
        let drift = check(dir.path()).unwrap();
        assert_eq!(drift.differ, vec![window]);
        assert_eq!(
            drift.extra,
            vec![Path::new("wire").join("touchdown.old.v0.schema.json")]
        );
    }

    /// Each message's serialised fields are what its generated wire schema lists and requires.
    #[test]
    fn a_wire_schema_requires_what_serde_requires() {
        let s = Window::wire_schema();
        assert_eq!(s["$id"], "touchdown.window.v2");
        assert_eq!(s["additionalProperties"], false);
        let required: Vec<&str> = s["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        assert!(!required.contains(&"track"), "{required:?}");
        assert!(required.contains(&"points"), "{required:?}");
        assert_eq!(
            s["properties"]["vehicle"]["pattern"],
            crate::core::msg::ID_PATTERN
        );
        assert_eq!(s["properties"]["points"]["minItems"], 10);
        assert_eq!(s["properties"]["dt"]["exclusiveMinimum"], 0);
    }
}
