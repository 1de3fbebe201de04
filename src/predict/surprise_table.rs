//! A GAN's surprise references (`surprise.json` beside its ONNX files): the energy and
//! discriminator scores' distributions on normal training flights, written by
//! `touchdown fit surprise` and read by stage `surprise` ([`crate::core::surprise`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::core::surprise::Reference;

pub const FORMAT: &str = "touchdown.surprise.v1";
pub const FILE: &str = "surprise.json";

/// Which score decides an alert.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ScoreKind {
    /// The truth's energy ratio among the GAN's samples.
    Energy,
    /// The discriminator's logit of the window followed by the truth.
    Discriminator,
}

impl ScoreKind {
    pub fn name(self) -> &'static str {
        match self {
            ScoreKind::Energy => "energy",
            ScoreKind::Discriminator => "discriminator",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SurpriseFile {
    pub format: String,
    /// Samples per window the energy reference was made with (the stage must draw as many).
    pub samples: usize,
    pub dt: f64,
    /// The score alerts use unless a pipeline says otherwise: the one that detected more in
    /// `touchdown alerts` at the same false-alarm rate.
    pub default_score: ScoreKind,
    pub energy: Reference,
    pub discriminator: Reference,
    /// Where the references come from, in words, and the flights.
    pub data: Vec<String>,
    pub flights: Vec<String>,
    pub windows: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum SurpriseFileError {
    #[error("{path}: {why}")]
    File { path: PathBuf, why: String },
}

impl SurpriseFile {
    pub fn load(dir: &Path) -> Result<Self, SurpriseFileError> {
        let path = dir.join(FILE);
        let err = |why: String| SurpriseFileError::File {
            path: path.clone(),
            why,
        };
        let text = std::fs::read_to_string(&path).map_err(|e| {
            err(format!(
                "{e} (write it with `touchdown fit surprise --gan-model {}`)",
                dir.display()
            ))
        })?;
        let f: SurpriseFile = serde_json::from_str(&text).map_err(|e| err(e.to_string()))?;
        if f.format != FORMAT {
            return Err(err(format!("format {:?}, expected {FORMAT:?}", f.format)));
        }
        for (name, r) in [("energy", &f.energy), ("discriminator", &f.discriminator)] {
            if r.quantiles.len() < 2
                || r.quantiles
                    .windows(2)
                    .any(|w| w[0].partial_cmp(&w[1]).is_none_or(|o| o.is_gt()))
            {
                return Err(err(format!(
                    "{name}: quantiles must be at least 2, ascending"
                )));
            }
        }
        if f.samples < 2 {
            return Err(err(format!("samples = {} must be >= 2", f.samples)));
        }
        Ok(f)
    }

    pub fn save(&self, dir: &Path) -> Result<(), SurpriseFileError> {
        let path = dir.join(FILE);
        let text = serde_json::to_string_pretty(self).map_err(|e| SurpriseFileError::File {
            path: path.clone(),
            why: e.to_string(),
        })?;
        std::fs::write(&path, text + "\n").map_err(|e| SurpriseFileError::File {
            path,
            why: e.to_string(),
        })
    }

    pub fn reference(&self, kind: ScoreKind) -> &Reference {
        match kind {
            ScoreKind::Energy => &self.energy,
            ScoreKind::Discriminator => &self.discriminator,
        }
    }
}
