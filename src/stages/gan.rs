//! Stage `gan`: the paper's generator, through ONNX Runtime, batched across vehicles.
//!
//! Windows are collected for up to `max_wait_ms` or `max_batch` windows, whichever comes first;
//! the encoder runs once on the batch and the decoder once on `samples` noise draws of every
//! window (seeded per window, so batching does not change the result). Each prediction carries the samples and their mean as the point prediction.
//! Build fails at once if ONNX Runtime's library is missing, the model's interface or metadata
//! is wrong, or its dt differs from the window stage's. Windows that are non-finite or of another
//! dt or frame are dropped and counted. End of input: answers what is batched, then ends.

use std::path::PathBuf;

use serde::Deserialize;
use tracing::info;

use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BatchTimer, BuildCx, BuildError, Component, ComponentError, Io, Recv};
use crate::core::msg::{Prediction, Window, now_ns};
use crate::core::sampling::Design;
use crate::predict::gan::{Generator, window_noise_into};
use crate::stages::prediction::{check_dt, prediction_model, refuse, window_dt};

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GanConfig {
    /// Model directory (encoder.onnx, decoder.onnx); relative to the pipeline file.
    pub model: PathBuf,
    /// Noise samples per window.
    #[serde(default = "default_samples")]
    pub samples: usize,
    #[serde(default)]
    pub seed: u64,
    /// How a window's K noise rows depend on each other (`lhs` or `antithetic`).
    #[serde(default)]
    pub noise: Design,
    /// Most windows in one batch.
    #[serde(default = "default_max_batch")]
    pub max_batch: usize,
    /// Longest a window waits for others to join its batch, milliseconds.
    #[serde(default = "default_max_wait_ms")]
    pub max_wait_ms: f64,
    /// ONNX Runtime intra-op threads.
    #[serde(default = "default_threads")]
    pub threads: usize,
    /// `f32` (the exported networks, the default) or `int8` (the decoder's quantised copy,
    /// faster, but a window's prediction then depends on its batch:
    /// [`crate::predict::precision`]).
    #[serde(default)]
    pub precision: crate::predict::precision::Precision,
}

fn default_samples() -> usize {
    20
}
fn default_max_batch() -> usize {
    64
}
fn default_max_wait_ms() -> f64 {
    2.0
}
fn default_threads() -> usize {
    1
}

impl Spec for GanConfig {
    fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.samples == 0 {
            out.push("samples must be >= 1".into());
        }
        if self.max_batch == 0 {
            out.push("max_batch must be >= 1".into());
        }
        if self.max_wait_ms.is_nan() || self.max_wait_ms < 0.0 {
            out.push(format!("max_wait_ms = {} must be >= 0", self.max_wait_ms));
        }
        out
    }

    fn accepts(&self, t: &Topic) -> bool {
        *t == Topic::Window
    }

    fn emits(&self, t: &Topic) -> bool {
        matches!(t, Topic::Prediction { .. })
    }

    fn samples(&self) -> Option<usize> {
        Some(self.samples)
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for GanConfig {
    const TYPE: &'static str = "gan";
    const ROLE: Role = Role::Stage;
}

impl GanConfig {
    pub fn build(&self, cx: &BuildCx) -> Result<GanStage, BuildError> {
        let model_name = prediction_model(cx)?;
        let dir = cx.resolve(&self.model);
        let generator = Generator::open_in(&dir, self.threads, self.precision)?;
        check_dt(&dir, generator.dt, window_dt(cx)?)?;
        info!(model = %dir.display(), noise_dim = generator.noise_dim, "gan model loaded");
        Ok(GanStage {
            cfg: self.clone(),
            generator,
            model_name,
        })
    }
}

pub struct GanStage {
    cfg: GanConfig,
    generator: Generator,
    model_name: String,
}

impl GanStage {
    fn answer(&mut self, io: &mut Io, batch: &mut Vec<Window>) -> Result<(), ComponentError> {
        if batch.is_empty() {
            return Ok(());
        }
        let obs: Vec<_> = batch.iter().map(|w| w.points).collect();
        let (k, d) = (self.cfg.samples, self.generator.noise_dim);
        let mut z: Vec<f32> = Vec::with_capacity(batch.len() * k * d);
        for w in batch.iter() {
            window_noise_into(
                &mut z,
                self.cfg.seed,
                &w.vehicle,
                w.seq,
                k,
                d,
                self.cfg.noise,
            );
        }
        let out = self.generator.predict(&obs, &z, k)?;
        let now = now_ns();
        for (w, s) in batch.drain(..).zip(out) {
            let p = Prediction {
                site: w.site,
                vehicle: w.vehicle,
                frame: w.frame,
                model: self.model_name.clone(),
                model_version: self.generator.version.clone(),
                window_seq: w.seq,
                t_last_ns: w.t_last_ns,
                dt: w.dt,
                points: s.mean,
                samples: Some(s.samples),
                cov: None,
                window_created_ns: w.created_ns,
                predicted_ns: now,
            };
            io.publish(&p.vehicle.clone(), &p)?;
        }
        Ok(())
    }
}

impl Component for GanStage {
    fn run(mut self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        let dt = self.generator.dt.unwrap_or(f64::NAN);
        let frame = self.generator.frame.clone();
        let mut batch: Vec<Window> = Vec::with_capacity(self.cfg.max_batch);
        let mut timer = BatchTimer::new(self.cfg.max_wait_ms);
        loop {
            match io.recv_until(timer.deadline(batch.len())) {
                Recv::Msg(m) => {
                    let Some(w) = io.decode::<Window>(m.payload) else {
                        continue;
                    };
                    if let Some((reason, detail)) = refuse(&w, dt, &frame) {
                        io.drop_msg(reason, detail);
                        continue;
                    }
                    batch.push(w);
                    if batch.len() >= self.cfg.max_batch {
                        self.answer(io, &mut batch)?;
                    }
                }
                Recv::Timeout => self.answer(io, &mut batch)?,
                Recv::End => {
                    self.answer(io, &mut batch)?;
                    return Ok(());
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::bus::Topic;
    use crate::component::UpstreamDt;
    use crate::component::harness::{self, drive};
    use crate::core::msg::AnyMessage;

    fn window(vehicle: &str, seq: u64) -> Window {
        Window {
            site: "t".into(),
            vehicle: vehicle.into(),
            frame: "site-enu".into(),
            dt: 0.1,
            max_gap: 0.5,
            points: std::array::from_fn(|k| {
                [
                    0.4 - 0.02 * k as f64,
                    0.1 * seq as f64,
                    1.0 - 0.06 * k as f64,
                ]
            }),
            t_last_ns: seq as i64,
            seq,
            track: 0,
            created_ns: 3,
        }
    }

    fn model_cx<'a>(out: &'a Topic, dt: f64) -> BuildCx<'a> {
        harness::cx(
            Path::new(env!("CARGO_MANIFEST_DIR")),
            "gan",
            &[Topic::Window],
            Some(out),
            UpstreamDt::Known(dt),
        )
    }

    /// Over the in-memory bus, through ONNX Runtime: every window answered with its K samples
    /// and their mean, exactly as the generator gives them for the window's own seeded noise
    /// (so batching across vehicles changes nothing); a non-finite window counted.
    #[test]
    fn answers_every_window_with_its_seeded_samples() {
        let cfg: GanConfig =
            toml::from_str("model = \"models/gan-demo\"\nsamples = 6\nmax_batch = 3").unwrap();
        let out = Topic::Prediction {
            model: "gan".into(),
        };
        let stage = cfg.build(&model_cx(&out, 0.1)).expect("build");
        let mut ws: Vec<Window> = (0..7)
            .map(|i| window(if i % 2 == 0 { "a" } else { "b" }, i))
            .collect();
        let mut bad = window("a", 99);
        bad.points[0][2] = f64::INFINITY;
        ws.insert(3, bad);
        let msgs = ws
            .iter()
            .map(|w| (w.vehicle.clone(), AnyMessage::Window(w.clone())))
            .collect();
        let d = drive(
            Box::new(stage),
            "t",
            &[(Topic::Window, msgs)],
            Some(&out),
            2,
        )
        .unwrap();
        d.assert_ran();
        let preds = d.messages::<Prediction>();
        assert_eq!(preds.len(), 7);
        assert_eq!(d.counters.dropped.get("non_finite"), Some(&1));
        let mut g = Generator::open(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("models/gan-demo"),
            1,
        )
        .unwrap();
        for p in &preds {
            let w = window(&p.vehicle, p.window_seq);
            let mut z = Vec::new();
            window_noise_into(
                &mut z,
                0,
                &w.vehicle,
                w.seq,
                6,
                g.noise_dim,
                Design::default(),
            );
            let want = g.predict(&[w.points], &z, 6).unwrap().remove(0);
            assert_eq!(p.points, want.mean);
            assert_eq!(p.samples.as_deref(), Some(want.samples.as_slice()));
        }
    }

    /// `precision = "int8"` runs the quantised decoder: every window still answered, each within
    /// millimetres of f32's prediction but not equal to it, and marked as int8's in its version;
    /// a directory without the int8 copy is refused naming it.
    #[test]
    fn int8_answers_near_f32_marks_its_version_and_needs_its_file() {
        let out = Topic::Prediction {
            model: "gan".into(),
        };
        let ws: Vec<Window> = (0..6).map(|i| window("a", i)).collect();
        let run = |precision: &str| {
            let cfg: GanConfig = toml::from_str(&format!(
                "model = \"models/gan-demo\"\nsamples = 6\nprecision = \"{precision}\""
            ))
            .unwrap();
            let stage = cfg.build(&model_cx(&out, 0.1)).expect("build");
            let msgs = ws
                .iter()
                .map(|w| (w.vehicle.clone(), AnyMessage::Window(w.clone())))
                .collect();
            let d = drive(
                Box::new(stage),
                "t",
                &[(Topic::Window, msgs)],
                Some(&out),
                2,
            )
            .unwrap();
            d.assert_ran();
            d.messages::<Prediction>()
        };
        let (f32s, int8s) = (run("f32"), run("int8"));
        assert_eq!(int8s.len(), ws.len());
        let mut largest: f64 = 0.0;
        for (f, q) in f32s.iter().zip(&int8s) {
            assert_eq!((f.window_seq, &f.vehicle), (q.window_seq, &q.vehicle));
            assert_eq!(q.model_version, format!("{}+int8", f.model_version));
            for (a, b) in f.points.iter().zip(&q.points) {
                for k in 0..3 {
                    largest = largest.max((a[k] - b[k]).abs());
                }
            }
        }
        assert!(
            largest > 0.0 && largest < 5e-3,
            "largest difference {largest} m"
        );

        let tmp = tempfile::tempdir().unwrap();
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/gan-demo");
        for f in ["encoder.onnx", "decoder.onnx"] {
            std::fs::copy(src.join(f), tmp.path().join(f)).unwrap();
        }
        let cfg: GanConfig = toml::from_str(&format!(
            "model = {:?}\nprecision = \"int8\"",
            tmp.path().display().to_string()
        ))
        .unwrap();
        match cfg.build(&model_cx(&out, 0.1)) {
            Err(BuildError::ModelInterface(e)) => {
                assert!(e.to_string().contains("decoder.int8.onnx"), "{e}")
            }
            Err(e) => panic!("expected ModelInterface, got {e}"),
            Ok(_) => panic!("a directory without decoder.int8.onnx was accepted at int8"),
        }
    }

    #[test]
    fn a_model_of_another_dt_is_refused_and_a_missing_one_named() {
        let cfg: GanConfig = toml::from_str("model = \"models/gan-demo\"").unwrap();
        let out = Topic::Prediction {
            model: "gan".into(),
        };
        assert!(matches!(
            cfg.build(&model_cx(&out, 0.2)),
            Err(BuildError::DtMismatch { .. })
        ));
        let missing: GanConfig = toml::from_str("model = \"models/no-such-model\"").unwrap();
        match missing.build(&model_cx(&out, 0.1)) {
            Err(BuildError::ModelInterface(e)) => {
                assert!(e.to_string().contains("no-such-model"), "{e}")
            }
            Err(e) => panic!("expected ModelInterface, got {e}"),
            Ok(_) => panic!("a missing model was accepted"),
        }
    }
}
