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

use super::onnx::{Model, OnnxError, Port};
use super::precision::Precision;
use crate::core::msg::{HORIZON, Point};
use crate::core::trajectory::{Samples, mean_of};

pub const FORMAT: &str = "touchdown.gan.v1";

const OBS: Port = Port {
    name: "obs",
    dims: &[None, Some(HORIZON as i64), Some(3)],
};
const PRED: Port = Port {
    name: "pred",
    dims: &[None, Some(HORIZON as i64), Some(3)],
};

/// The model's code version as predictions and scores record it, marked `+int8` when the
/// quantised decoder made them.
fn versioned(meta: &BTreeMap<String, String>, precision: Precision) -> String {
    let v = meta
        .get("code_version")
        .cloned()
        .unwrap_or_else(|| "unknown".into());
    match precision {
        Precision::F32 => v,
        Precision::Int8 => format!("{v}+int8"),
    }
}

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
    /// Per-step spread gains from `spread.json` (every gain 1 without it), applied to every
    /// window's samples around their mean.
    pub spread: super::spread::Spread,
}

/// Standard-normal noise for one window, `k` rows of `d`, from a generator seeded by (`seed`,
/// vehicle, window seq): the same window always gets the same noise, however it was batched.
///
/// Rows follow `design` ([`crate::core::sampling`]): each row is a N(0, I) draw, so every sample is an
/// honest draw from the model, but the rows are paired and stratified so that the mean of the K
/// samples, the point prediction, settles with few of them (`touchdown eval --noise`).
pub fn window_noise(
    seed: u64,
    vehicle: &str,
    seq: u64,
    k: usize,
    d: usize,
    design: crate::core::sampling::Design,
) -> Vec<f32> {
    let mut z = Vec::with_capacity(k * d);
    window_noise_into(&mut z, seed, vehicle, seq, k, d, design);
    z
}

/// [`window_noise`] appended to `out`: a batch's noise in one buffer, no per-window vector.
pub fn window_noise_into(
    out: &mut Vec<f32>,
    seed: u64,
    vehicle: &str,
    seq: u64,
    k: usize,
    d: usize,
    design: crate::core::sampling::Design,
) {
    use rand::SeedableRng;
    // FNV-1a: a stable hash of the vehicle id (std's hasher is not stable across releases).
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in vehicle.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    let mut rng =
        rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ h ^ seq.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let start = out.len();
    out.resize(start + k * d, 0.0);
    crate::core::sampling::fill_symmetric_rows(&mut rng, design, &mut out[start..], d, |u| {
        crate::core::sampling::half_normal(u) as f32
    });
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
        Self::open_in(dir, threads, Precision::F32)
    }

    /// [`Generator::open`] of the model's networks in `precision`.
    pub fn open_in(dir: &Path, threads: usize, precision: Precision) -> Result<Self, OnnxError> {
        // Only the decoder has an int8 copy (crate::predict::precision).
        let enc_path = dir.join("encoder.onnx");
        let dec_path = precision.file(dir, "decoder")?;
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
        let spread = super::spread::Spread::load(dir).map_err(
            |super::spread::SpreadError::File { path, why }| OnnxError::Interface {
                path,
                what: why,
            },
        )?;
        Ok(Self {
            dir: dir.to_path_buf(),
            spread,
            state,
            noise_dim,
            dt,
            frame: get("frame")?,
            version: versioned(&meta, precision),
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
                let mut s = Samples {
                    mean: mean_of(&samples),
                    samples,
                };
                self.spread.apply(&mut s);
                s
            })
            .collect())
    }
}

/// Floating-point operations of the generator's matrix products (2 per multiply-add; the
/// element-wise gate arithmetic, about 1% more, is left out), from the `config` metadata.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flops {
    /// The encoder, once per window.
    pub encoder: f64,
    /// The decoder (context MLP and the 10-step roll-out), once per sample.
    pub decoder: f64,
}

impl Flops {
    /// FLOPs of one window with `k` samples, encoded once (touchdown's way).
    pub fn split(&self, k: usize) -> f64 {
        self.encoder + k as f64 * self.decoder
    }
    /// FLOPs of one window with `k` samples, the full generator run per sample.
    pub fn naive(&self, k: usize) -> f64 {
        k as f64 * (self.encoder + self.decoder)
    }
}

/// The generator's configuration as the training code records it (`config` metadata).
#[derive(Debug, Clone, serde::Deserialize)]
struct Architecture {
    embedding: usize,
    hidden: usize,
    noise_dim: usize,
    gen_mlp: Vec<usize>,
    mode: String,
    #[serde(default)]
    injection: Option<String>,
    #[serde(default)]
    step_feature: bool,
    #[serde(default)]
    noise_head: bool,
    #[serde(default)]
    noise_gate: bool,
    #[serde(default)]
    pull: bool,
}

impl Generator {
    /// FLOPs per window and per sample, from the model's `config` metadata.
    pub fn flops(&self) -> Result<Flops, OnnxError> {
        let path = self.dir.join("encoder.onnx");
        let text = self
            .metadata
            .get("config")
            .ok_or_else(|| interface(&path, "metadata has no \"config\"".into()))?;
        Flops::of_config(text).map_err(|e| interface(&path, format!("metadata config: {e}")))
    }
}

impl Flops {
    /// From the training code's config JSON (embedding, hidden, noise_dim, gen_mlp, mode,
    /// injection, step_feature, noise_head, noise_gate, pull).
    pub fn of_config(text: &str) -> Result<Flops, serde_json::Error> {
        let c: Architecture = serde_json::from_str(text)?;
        let input = if c.mode == "paper" { 3.0 } else { 6.0 };
        let (e, h) = (c.embedding as f64, c.hidden as f64);
        let lstm = |x: f64| 2.0 * 4.0 * h * (x + h);
        let per_step = if c.injection.as_deref() == Some("steps") {
            (c.noise_dim / HORIZON) as f64
        } else {
            0.0
        };
        let ctx_noise = if per_step > 0.0 {
            0.0
        } else {
            c.noise_dim as f64
        };
        let mut dims = vec![h + ctx_noise];
        dims.extend(c.gen_mlp.iter().map(|v| *v as f64));
        dims.push(h);
        let context: f64 = dims.windows(2).map(|w| 2.0 * w[0] * w[1]).sum();
        let step_in = e + per_step + if c.step_feature { 1.0 } else { 0.0 };
        // The output head: from the decoder's state, and with noise_head also each step's noise
        // and its uniform transform; gated, those reach it through a map and a per-axis gate.
        let head = if c.noise_gate {
            2.0 * h * 3.0 + 2.0 * (2.0 * per_step) * 3.0 + 2.0 * h * 3.0
        } else if c.noise_head {
            2.0 * (h + 2.0 * per_step) * 3.0
        } else {
            2.0 * h * 3.0
        };
        // pull: each step adds a per-axis multiple of its start position (a multiply and an add).
        let head = head + if c.pull { 2.0 * 3.0 } else { 0.0 };
        Ok(Flops {
            encoder: (HORIZON - 1) as f64 * (2.0 * input * e + lstm(e)),
            decoder: context + HORIZON as f64 * (2.0 * input * e + lstm(step_in) + head),
        })
    }
}

/// The discriminator (`discriminator.onnx`): scores 20-point trajectories (observed then
/// future), a logit, real high.
pub struct Discriminator {
    pub model: Model,
    /// The model's code version, as scores record it.
    pub version: String,
}

const TRAJ: Port = Port {
    name: "traj",
    dims: &[None, Some(2 * HORIZON as i64), Some(3)],
};
const SCORE: Port = Port {
    name: "score",
    dims: &[None],
};

impl Discriminator {
    /// Opens `dir/discriminator.onnx` (one intra-op thread) and checks its interface.
    pub fn open(dir: &Path) -> Result<Self, OnnxError> {
        let model = Model::open(&dir.join("discriminator.onnx"), &[TRAJ], &[SCORE], 1)?;
        let version = versioned(&model.metadata, Precision::F32);
        Ok(Self { model, version })
    }

    /// One score per trajectory, all in one run.
    pub fn score<'a>(
        &mut self,
        trajs: impl ExactSizeIterator<Item = (&'a [Point; HORIZON], &'a [Point; HORIZON])>,
    ) -> Result<Vec<f64>, OnnxError> {
        let n = trajs.len();
        let mut flat: Vec<f32> = Vec::with_capacity(n * 2 * HORIZON * 3);
        for (obs, fut) in trajs {
            flat.extend(obs.iter().chain(fut).flatten().map(|v| *v as f32));
        }
        // Borrow the path beside the session (disjoint fields): no per-call copy.
        let path = &self.model.path;
        let err = |e: ort::Error| OnnxError::Model {
            path: path.clone(),
            why: e.to_string(),
        };
        let input = Tensor::from_array(([n, 2 * HORIZON, 3], flat)).map_err(err)?;
        let out = self
            .model
            .session
            .run(ort::inputs!["traj" => input])
            .map_err(err)?;
        let (_, scores) = out["score"].try_extract_tensor::<f32>().map_err(err)?;
        Ok(scores.iter().map(|v| f64::from(*v)).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_noise_is_seeded_and_antithetic() {
        let lhs = crate::core::sampling::Design::Lhs;
        let z = window_noise(7, "uas-1", 3, 5, 4, lhs);
        assert_eq!(z.len(), 20);
        assert_eq!(z, window_noise(7, "uas-1", 3, 5, 4, lhs));
        assert_ne!(z, window_noise(7, "uas-1", 4, 5, 4, lhs));
        assert_ne!(z, window_noise(7, "uas-2", 3, 5, 4, lhs));
        assert_ne!(
            z,
            window_noise(
                7,
                "uas-1",
                3,
                5,
                4,
                crate::core::sampling::Design::Antithetic
            )
        );
        for pair in [0, 2] {
            for i in 0..4 {
                assert_eq!(z[(pair + 1) * 4 + i], -z[pair * 4 + i]);
            }
        }
        // Rows 0, 2 and 4 are independent draws.
        assert_ne!(z[0..4], z[8..12]);
        assert_ne!(z[8..12], z[16..20]);
    }

    #[test]
    fn paper_size_costs_about_3_2_mflop_a_sample() {
        // The brief's figure for embedding 32, hidden 128: about 3.2 MFLOP a full generator run.
        let f = Flops::of_config(
            r#"{"embedding":32,"hidden":128,"noise_dim":8,"gen_mlp":[64],"mode":"pad"}"#,
        )
        .expect("config");
        assert_eq!(f.encoder, 9.0 * (2.0 * 6.0 * 32.0 + 8.0 * 128.0 * 160.0));
        assert_eq!(
            f.decoder,
            2.0 * (136.0 * 64.0 + 64.0 * 128.0)
                + 10.0 * (2.0 * 6.0 * 32.0 + 8.0 * 128.0 * 160.0 + 2.0 * 128.0 * 3.0)
        );
        let naive = f.naive(1);
        assert!((3.1e6..3.3e6).contains(&naive), "{naive}");
        // Encoding once saves K - 1 encoder runs a window.
        assert_eq!(f.naive(20) - f.split(20), 19.0 * f.encoder);
        // Per-step noise moves the noise from the context MLP into each decoder step.
        let s = Flops::of_config(
            r#"{"embedding":32,"hidden":128,"noise_dim":40,"gen_mlp":[64],"mode":"pad","injection":"steps"}"#,
        )
        .expect("config");
        assert_eq!(
            s.decoder - f.decoder,
            10.0 * 8.0 * 128.0 * 4.0 - 2.0 * 8.0 * 64.0
        );
        // The direct noise paths: 8 more head inputs a step (4 noise values and their uniform
        // transforms); gated, an 8 -> 3 map and a 128 -> 3 gate beside the 128 -> 3 head.
        let with = |extra: &str| {
            Flops::of_config(&format!(
                r#"{{"embedding":32,"hidden":128,"noise_dim":40,"gen_mlp":[64],"mode":"pad","injection":"steps"{extra}}}"#
            ))
            .expect("config")
        };
        assert_eq!(
            with(r#","noise_head":true"#).decoder - s.decoder,
            10.0 * 2.0 * 8.0 * 3.0
        );
        assert_eq!(
            with(r#","noise_head":true,"noise_gate":true"#).decoder - s.decoder,
            10.0 * (2.0 * 8.0 * 3.0 + 2.0 * 128.0 * 3.0)
        );
        // The pull: a multiply and an add per axis and step.
        assert_eq!(
            with(r#","pull":true"#).decoder - s.decoder,
            10.0 * 2.0 * 3.0
        );
    }
}
