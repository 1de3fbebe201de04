//! ONNX Runtime: finding its shared library, opening models, and checking their interface.
//!
//! `ort` is built with `load-dynamic`: nothing is downloaded at build time, and the library is
//! loaded when the first model is opened. It is looked up, in order, at `$ORT_DYLIB_PATH`, then
//! where `./ops/*` installs it (`.tools/onnxruntime/` of the checkout, from PyPI's
//! `onnxruntime==1.31.1` wheel), under the current directory or its parents, then beside the
//! executable or its parents ([`crate::core::locate`]). A missing library is a clear start-up
//! error, never a hang.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::session::Session;
use thiserror::Error;

/// File name of the library inside `.tools/onnxruntime/`.
pub const LIBRARY: &str = "libonnxruntime.so";

#[derive(Debug, Error, Clone, PartialEq)]
pub enum OnnxError {
    #[error(
        "ONNX Runtime library not found (looked at {looked:?}); run ./ops/test or ./ops/demo, which install it, or set ORT_DYLIB_PATH to libonnxruntime.so 1.31"
    )]
    NoLibrary { looked: Vec<PathBuf> },
    #[error("cannot load ONNX Runtime from {path}: {why}")]
    Load { path: PathBuf, why: String },
    #[error("{path}: {why}")]
    Model { path: PathBuf, why: String },
    #[error("{path}: {what}")]
    Interface { path: PathBuf, what: String },
}

/// Where the library is, or every place that was tried.
pub fn library_path() -> Result<PathBuf, OnnxError> {
    let mut looked = Vec::new();
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Ok(p);
        }
        // An explicit setting that is wrong is an error, not a reason to look elsewhere.
        return Err(OnnxError::NoLibrary { looked: vec![p] });
    }
    let rel = Path::new(".tools/onnxruntime").join(LIBRARY);
    match crate::core::locate::find(&rel) {
        Ok(p) if p.is_file() => Ok(p),
        Ok(p) => {
            looked.push(p);
            Err(OnnxError::NoLibrary { looked })
        }
        Err(tried) => {
            looked.extend(tried);
            Err(OnnxError::NoLibrary { looked })
        }
    }
}

static ENV: OnceLock<Result<Environment, OnnxError>> = OnceLock::new();

/// The process's ONNX Runtime environment, loading the library on first use.
pub fn environment() -> Result<&'static Environment, OnnxError> {
    ENV.get_or_init(|| {
        let path = library_path()?;
        let load = |e: &dyn std::fmt::Display| OnnxError::Load {
            path: path.clone(),
            why: e.to_string(),
        };
        ort::init_from(&path)
            .map_err(|e| load(&e))?
            .with_name("touchdown")
            .build()
            .map_err(|e| load(&e))
    })
    .as_ref()
    .map_err(Clone::clone)
}

/// An expected input or output: its name and dimensions (`None` = dynamic, e.g. the batch; no
/// dimensions at all = any shape).
#[derive(Debug, Clone, Copy)]
pub struct Port<'a> {
    pub name: &'a str,
    pub dims: &'a [Option<i64>],
}

/// An opened model whose interface has been checked.
#[derive(Debug)]
pub struct Model {
    pub path: PathBuf,
    pub session: Session,
    /// The model's custom metadata (`metadata_props`).
    pub metadata: BTreeMap<String, String>,
}

fn describe(dims: &[i64]) -> String {
    let d: Vec<String> = dims
        .iter()
        .map(|v| if *v < 0 { "?".into() } else { v.to_string() })
        .collect();
    format!("[{}]", d.join(","))
}

fn check_ports(
    path: &Path,
    what: &str,
    have: &[ort::value::Outlet],
    want: &[Port],
) -> Result<(), OnnxError> {
    let bad = |w: String| OnnxError::Interface {
        path: path.to_path_buf(),
        what: w,
    };
    let names: Vec<&str> = have.iter().map(|o| o.name()).collect();
    if names.len() != want.len() {
        let w: Vec<&str> = want.iter().map(|p| p.name).collect();
        return Err(bad(format!("{what}s are {names:?}, expected {w:?}")));
    }
    for (o, p) in have.iter().zip(want) {
        if o.name() != p.name {
            return Err(bad(format!(
                "{what} {:?} where {:?} was expected",
                o.name(),
                p.name
            )));
        }
        let ty = o.dtype().tensor_type();
        if ty != Some(ort::value::TensorElementType::Float32) {
            return Err(bad(format!(
                "{what} {:?} has type {ty:?}, expected float32",
                p.name
            )));
        }
        let shape: Vec<i64> = o
            .dtype()
            .tensor_shape()
            .map(|s| s.to_vec())
            .unwrap_or_default();
        let ok = p.dims.is_empty()
            || shape.len() == p.dims.len()
                && shape.iter().zip(p.dims).all(|(h, w)| match w {
                    Some(n) => h == n,
                    None => true,
                });
        if !ok {
            let w: Vec<i64> = p.dims.iter().map(|d| d.unwrap_or(-1)).collect();
            return Err(bad(format!(
                "{what} {:?} has shape {}, expected {}",
                p.name,
                describe(&shape),
                describe(&w)
            )));
        }
    }
    Ok(())
}

impl Model {
    /// Opens `path` with `threads` intra-op threads and checks its inputs and outputs.
    pub fn open(
        path: &Path,
        inputs: &[Port],
        outputs: &[Port],
        threads: usize,
    ) -> Result<Self, OnnxError> {
        let m = Self::load(path, threads)?;
        m.expect(inputs, outputs)?;
        Ok(m)
    }

    /// Checks the inputs and outputs, in order.
    pub fn expect(&self, inputs: &[Port], outputs: &[Port]) -> Result<(), OnnxError> {
        check_ports(&self.path, "input", self.session.inputs(), inputs)?;
        check_ports(&self.path, "output", self.session.outputs(), outputs)
    }

    pub fn output_names(&self) -> Vec<String> {
        self.session
            .outputs()
            .iter()
            .map(|o| o.name().to_string())
            .collect()
    }

    /// Opens `path` without checking its interface.
    pub fn load(path: &Path, threads: usize) -> Result<Self, OnnxError> {
        let env = environment()?;
        let err = |e: &dyn std::fmt::Display| OnnxError::Model {
            path: path.to_path_buf(),
            why: e.to_string(),
        };
        if !path.is_file() {
            return Err(err(&"no such file"));
        }
        let session = Session::builder(env)
            .map_err(|e| err(&e))?
            .with_intra_threads(threads.max(1))
            .map_err(|e| err(&e))?
            .with_inter_threads(1)
            .map_err(|e| err(&e))?
            .commit_from_file(path)
            .map_err(|e| err(&e))?;
        let md = session.metadata().map_err(|e| err(&e))?;
        let mut metadata = BTreeMap::new();
        for k in md.custom_keys().map_err(|e| err(&e))? {
            if let Some(v) = md.custom(&k) {
                metadata.insert(k, v);
            }
        }
        drop(md);
        Ok(Model {
            path: path.to_path_buf(),
            session,
            metadata,
        })
    }

    /// A metadata value, or an error naming the missing key.
    pub fn meta(&self, key: &str) -> Result<&str, OnnxError> {
        self.metadata
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| OnnxError::Interface {
                path: self.path.clone(),
                what: format!(
                    "metadata has no {key:?} (keys: {:?})",
                    self.metadata.keys().collect::<Vec<_>>()
                ),
            })
    }
}
