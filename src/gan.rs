//! The GAN generator, run through ONNX Runtime: the encoder once per window, the decoder once
//! per noise sample, all windows of a batch and all their samples in one call each.
//!
//! A model directory (written by `python -m touchdown_models.train`) holds `encoder.onnx`
//! (`obs` [B,10,3] → the generator's state, one or more tensors with the batch first) and
//! `decoder.onnx` (that state, by the same names, and `z` [B,D] → `pred` [B,10,3], absolute
//! points), with `touchdown.gan.v1` metadata: dt, frame, noise_dim, validation errors. The
//! caller draws z, so predictions are reproducible under a seed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ort::value::Tensor;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::msg::{HORIZON, Point};
use crate::onnx::{Model, OnnxError, Port};

pub const FORMAT: &str = "touchdown.gan.v1";

const OBS: Port = Port {
    name: "obs",
    dims: &[None, Some(HORIZON as i64), Some(3)],
};
const PRED: Port = Port {
    name: "pred",
    dims: &[None, Some(HORIZON as i64), Some(3)],
};

/// A generator split into encoder and decoder.
#[derive(Debug)]
pub struct Generator {
    pub dir: PathBuf,
    encoder: Model,
    decoder: Model,
    /// Names of the state tensors, in the encoder's output order.
    state: Vec<String>,
    pub noise_dim: usize,
    /// Seconds per step; `None` for windows without a fixed step.
    pub dt: Option<f64>,
    pub frame: String,
    pub version: String,
    pub metadata: BTreeMap<String, String>,
}

/// Standard-normal noise for one window, `k` rows of `d`, from a generator seeded by (`seed`,
/// vehicle, window seq): the same window always gets the same noise, however it was batched.
pub fn window_noise(seed: u64, vehicle: &str, seq: u64, k: usize, d: usize) -> Vec<f32> {
    use rand::SeedableRng;
    // FNV-1a: a stable hash of the vehicle id (std's hasher is not stable across releases).
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in vehicle.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    let mut rng =
        rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ h ^ seq.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    (0..k * d)
        .map(|_| StandardNormal.sample(&mut rng))
        .collect()
}

/// Predictions for one window: K samples and their mean.
#[derive(Debug, Clone, PartialEq)]
pub struct Samples {
    pub mean: [Point; HORIZON],
    pub samples: Vec<[Point; HORIZON]>,
}

fn interface(path: &Path, what: String) -> OnnxError {
    OnnxError::Interface {
        path: path.to_path_buf(),
        what,
    }
}

impl Generator {
    /// Opens `dir/encoder.onnx` and `dir/decoder.onnx` and checks that they fit each other.
    pub fn open(dir: &Path, threads: usize) -> Result<Self, OnnxError> {
        let enc_path = dir.join("encoder.onnx");
        let dec_path = dir.join("decoder.onnx");
        // The encoder's outputs are the state the decoder takes, by the same names, any shape.
        let encoder = Model::load(&enc_path, threads)?;
        let state = encoder.output_names();
        if state.is_empty() {
            return Err(interface(&enc_path, "the encoder has no outputs".into()));
        }
        let any: Vec<Port> = state
            .iter()
            .map(|n| Port {
                name: n.as_str(),
                dims: &[],
            })
            .collect();
        encoder.expect(&[OBS], &any)?;
        let noise_dim: usize = encoder
            .meta("noise_dim")?
            .parse()
            .map_err(|e| interface(&enc_path, format!("metadata noise_dim: {e}")))?;
        let z_dims = [None, Some(noise_dim as i64)];
        let mut dec_inputs: Vec<Port> = state
            .iter()
            .map(|n| Port {
                name: n.as_str(),
                dims: &[],
            })
            .collect();
        dec_inputs.push(Port {
            name: "z",
            dims: &z_dims,
        });
        let decoder = Model::open(&dec_path, &dec_inputs, &[PRED], threads)?;
        let meta = encoder.metadata.clone();
        let get = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| interface(&enc_path, format!("metadata has no {k:?}")))
        };
        let format = get("touchdown.format")?;
        if format != FORMAT {
            return Err(interface(
                &enc_path,
                format!("format {format:?}, expected {FORMAT:?}"),
            ));
        }
        let dt = match get("dt")?.as_str() {
            "none" => None,
            s => Some(
                s.parse::<f64>()
                    .map_err(|e| interface(&enc_path, format!("metadata dt {s:?}: {e}")))?,
            ),
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            state,
            noise_dim,
            dt,
            frame: get("frame")?,
            version: meta
                .get("code_version")
                .cloned()
                .unwrap_or_else(|| "unknown".into()),
            metadata: meta,
            encoder,
            decoder,
        })
    }

    /// `k` samples for each window of `obs`, noise drawn from `rng`.
    pub fn sample(
        &mut self,
        obs: &[[Point; HORIZON]],
        k: usize,
        rng: &mut impl Rng,
    ) -> Result<Vec<Samples>, OnnxError> {
        let z: Vec<f32> = (0..obs.len() * k * self.noise_dim)
            .map(|_| StandardNormal.sample(rng))
            .collect();
        self.predict(obs, &z, k)
    }

    /// `k` samples for each window of `obs` from the given noise: `z` holds `obs.len() * k` rows
    /// of `noise_dim`, window-major (window i's sample s is row i*k + s).
    pub fn predict(
        &mut self,
        obs: &[[Point; HORIZON]],
        z: &[f32],
        k: usize,
    ) -> Result<Vec<Samples>, OnnxError> {
        let b = obs.len();
        if b == 0 || k == 0 {
            return Ok(Vec::new());
        }
        if z.len() != b * k * self.noise_dim {
            let what = format!(
                "{} noise values for {b} windows x {k} samples x {}",
                z.len(),
                self.noise_dim
            );
            return Err(interface(&self.dir, what));
        }
        let err = |p: &Path, e: ort::Error| OnnxError::Model {
            path: p.to_path_buf(),
            why: e.to_string(),
        };
        let flat: Vec<f32> = obs.iter().flatten().flatten().map(|v| *v as f32).collect();
        let enc_path = self.encoder.path.clone();
        let input = Tensor::from_array(([b, HORIZON, 3], flat)).map_err(|e| err(&enc_path, e))?;
        let out = self
            .encoder
            .session
            .run(ort::inputs!["obs" => input])
            .map_err(|e| err(&enc_path, e))?;
        // Each state row repeated k times: window i's samples are rows i*k .. i*k+k.
        let mut dec_in = Vec::with_capacity(self.state.len() + 1);
        for name in &self.state {
            let (shape, data) = out[name.as_str()]
                .try_extract_tensor::<f32>()
                .map_err(|e| err(&enc_path, e))?;
            let dims: Vec<usize> = shape.iter().map(|d| *d as usize).collect();
            let row = data.len() / b.max(1);
            let mut rep = Vec::with_capacity(data.len() * k);
            for r in data.chunks(row) {
                for _ in 0..k {
                    rep.extend_from_slice(r);
                }
            }
            let mut new_dims = dims.clone();
            new_dims[0] = b * k;
            let t = Tensor::from_array((new_dims, rep)).map_err(|e| err(&enc_path, e))?;
            dec_in.push((
                std::borrow::Cow::Owned(name.clone()),
                ort::session::SessionInputValue::from(t),
            ));
        }
        drop(out);
        let dec_path = self.decoder.path.clone();
        let zt = Tensor::from_array(([b * k, self.noise_dim], z.to_vec()))
            .map_err(|e| err(&dec_path, e))?;
        dec_in.push((
            std::borrow::Cow::Borrowed("z"),
            ort::session::SessionInputValue::from(zt),
        ));
        let out = self
            .decoder
            .session
            .run(dec_in)
            .map_err(|e| err(&dec_path, e))?;
        let (_, pred) = out["pred"]
            .try_extract_tensor::<f32>()
            .map_err(|e| err(&dec_path, e))?;
        let per = HORIZON * 3;
        Ok((0..b)
            .map(|i| {
                let samples: Vec<[Point; HORIZON]> = (0..k)
                    .map(|s| {
                        let o = (i * k + s) * per;
                        std::array::from_fn(|t| {
                            std::array::from_fn(|a| f64::from(pred[o + 3 * t + a]))
                        })
                    })
                    .collect();
                let mean = std::array::from_fn(|t| {
                    std::array::from_fn(|a| samples.iter().map(|s| s[t][a]).sum::<f64>() / k as f64)
                });
                Samples { mean, samples }
            })
            .collect())
    }
}
