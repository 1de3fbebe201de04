//! Which numbers a GAN generator runs in: `f32`, the exported graphs, or `int8`, where the
//! decoder (nine tenths of the generator's work) is its dynamically quantised copy
//! `decoder.int8.onnx` (its LSTMs' weights in int8; written by `python -m
//! touchdown_models.quantize DIR`). The encoder and the discriminator stay f32: their int8
//! copies missed the accuracy bar (models/README.md, "int8"). Stage `gan` takes
//! `precision = "…"`, `touchdown eval` and `touchdown bench precision` `--precision`.
//!
//! int8 is not the default: ONNX Runtime quantises the activations with one scale per call, so
//! a window's int8 prediction depends (by millimetres) on the windows batched with it, where
//! f32 gives every window the same prediction however it was batched.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::onnx::OnnxError;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// The exported graphs as trained (the default).
    #[default]
    F32,
    /// The decoder's LSTM weights in int8, its activations quantised per call (ONNX Runtime's
    /// dynamic quantisation).
    Int8,
}

impl Precision {
    /// The file of network `stem` (`decoder`) in `dir`; a missing int8 file is named with the
    /// command that makes it.
    pub fn file(self, dir: &Path, stem: &str) -> Result<PathBuf, OnnxError> {
        let path = match self {
            Precision::F32 => return Ok(dir.join(format!("{stem}.onnx"))),
            Precision::Int8 => dir.join(format!("{stem}.int8.onnx")),
        };
        if path.is_file() {
            Ok(path)
        } else {
            Err(OnnxError::Interface {
                path,
                what: format!(
                    "no int8 copy of {stem}.onnx (make it with: .venv/bin/python -m touchdown_models.quantize {})",
                    dir.display()
                ),
            })
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Precision::F32 => "f32",
            Precision::Int8 => "int8",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_is_the_exported_file_and_a_missing_int8_copy_says_how_to_make_it() {
        let dir = Path::new("models/no-such-model");
        assert_eq!(
            Precision::F32.file(dir, "encoder").unwrap(),
            dir.join("encoder.onnx")
        );
        let e = Precision::Int8
            .file(dir, "decoder")
            .unwrap_err()
            .to_string();
        assert!(e.contains("decoder.int8.onnx"), "{e}");
        assert!(e.contains("touchdown_models.quantize"), "{e}");
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/gan-demo");
        assert_eq!(
            Precision::Int8.file(&shipped, "decoder").unwrap(),
            shipped.join("decoder.int8.onnx")
        );
        let p: Precision = toml::from_str::<toml::Table>("p = \"int8\"").unwrap()["p"]
            .clone()
            .try_into()
            .unwrap();
        assert_eq!(p, Precision::Int8);
        assert!(
            toml::from_str::<toml::Table>("p = \"f16\"").unwrap()["p"]
                .clone()
                .try_into::<Precision>()
                .is_err()
        );
    }
}
