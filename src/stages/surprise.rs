//! Stage `surprise`: once a vehicle's real future has arrived, how surprising it is under the
//! GAN's prediction, and an alert on `touchdown/<site>/alert/<vehicle>` when it is more
//! surprising than `alpha` of normal training windows ([`crate::core::surprise`]).
//!
//! Inputs: `window` and one `prediction/<model>` carrying samples (the GAN's). The real future of
//! window s is the points of window s+10 on the same track, as stage `score` takes it. Both
//! scores are computed for every window: the energy ratio of the truth among the samples, and the
//! discriminator's logit of the window followed by the truth (batched, `max_batch`,
//! `max_wait_ms`). Each becomes a p-value against the model's `surprise.json` (written by
//! `touchdown fit surprise`); `score` chooses which one alerts (the file's default unless set).
//! Alerts are what it sends; drops name what was wrong (`no_samples`, `samples_mismatch`,
//! `future_missing`: a prediction evicted beyond `max_pending` before its window and future came).
//! A track's last second has no future and is not judged.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;

use serde::Deserialize;
use tracing::info;

use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BatchTimer, BuildCx, BuildError, Component, ComponentError, Io, Recv};
use crate::core::future::holds_future_of;
use crate::core::msg::{Alert, HORIZON, Point, Prediction, Window, now_ns};
use crate::core::surprise::energy_ratio;
use crate::predict::gan::Discriminator;
use crate::predict::surprise_table::{ScoreKind, SurpriseFile, SurpriseFileError};

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurpriseConfig {
    /// GAN model directory holding discriminator.onnx and surprise.json; relative to the
    /// pipeline file.
    pub model: PathBuf,
    /// Which score alerts; the model's `surprise.json` default if unset.
    #[serde(default)]
    pub score: Option<ScoreKind>,
    /// The false-alarm rate on normal training windows: alert when p < alpha.
    #[serde(default = "default_alpha")]
    pub alpha: f64,
    #[serde(default = "default_max_batch")]
    pub max_batch: usize,
    #[serde(default = "default_max_wait_ms")]
    pub max_wait_ms: f64,
    /// Predictions waiting for their future, at most (the oldest is dropped beyond).
    #[serde(default = "default_max_pending")]
    pub max_pending: usize,
    /// Windows kept for the predictions that need them (as observed points or as a future), at
    /// most: a model lagging behind the windows (a replay at full speed) still finds them.
    #[serde(default = "default_max_pending")]
    pub max_windows: usize,
}

fn default_alpha() -> f64 {
    0.01
}
fn default_max_batch() -> usize {
    256
}
fn default_max_wait_ms() -> f64 {
    5.0
}
fn default_max_pending() -> usize {
    65_536
}

impl Spec for SurpriseConfig {
    fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        if !(self.alpha > 0.0 && self.alpha < 1.0) {
            out.push(format!("alpha = {} must be in (0, 1)", self.alpha));
        }
        if self.max_batch == 0 || self.max_pending == 0 || self.max_windows == 0 {
            out.push("max_batch, max_pending and max_windows must be >= 1".into());
        }
        out
    }

    fn accepts(&self, t: &Topic) -> bool {
        matches!(t, Topic::Window | Topic::Prediction { .. })
    }

    fn emits(&self, t: &Topic) -> bool {
        *t == Topic::Alert
    }

    fn joins(&self) -> bool {
        true
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for SurpriseConfig {
    const TYPE: &'static str = "surprise";
    const ROLE: Role = Role::Stage;
}

impl SurpriseConfig {
    pub fn build(&self, cx: &BuildCx) -> Result<SurpriseStage, BuildError> {
        let ok = cx.inputs.len() == 2
            && cx.inputs[0] == Topic::Window
            && matches!(cx.inputs[1], Topic::Prediction { .. });
        if !ok {
            return Err(BuildError::Inputs {
                type_name: cx.type_name.to_string(),
                want: "window, then one prediction/<model> with samples",
            });
        }
        let dir = cx.resolve(&self.model);
        let table = SurpriseFile::load(&dir)
            .map_err(|SurpriseFileError::File { path, why }| BuildError::File { path, why })?;
        let model = Discriminator::open(&dir)?;
        let score = self.score.unwrap_or(table.default_score);
        info!(model = %dir.display(), score = score.name(), alpha = self.alpha, "surprise references loaded");
        Ok(SurpriseStage {
            cfg: self.clone(),
            score,
            table,
            model,
            windows: HashMap::new(),
            window_order: VecDeque::new(),
            waiting: HashMap::new(),
            order: VecDeque::new(),
            batch: Vec::new(),
        })
    }
}

/// A prediction whose future has arrived, waiting for the discriminator's batch.
struct Job {
    prediction: Prediction,
    obs: [Point; HORIZON],
    truth: [Point; HORIZON],
    energy: f64,
}

type Key = (String, u64);

pub struct SurpriseStage {
    cfg: SurpriseConfig,
    score: ScoreKind,
    table: SurpriseFile,
    model: Discriminator,
    /// Recent windows by vehicle and seq: a prediction's own and the one holding its future
    /// (by vehicle first, so a lookup borrows the prediction's vehicle rather than copying it).
    windows: HashMap<String, HashMap<u64, Window>>,
    /// The order `windows` came in, one entry each (the oldest is dropped first).
    window_order: VecDeque<Key>,
    /// Predictions waiting for their future, by (vehicle, window seq).
    waiting: HashMap<Key, Prediction>,
    order: VecDeque<Key>,
    batch: Vec<Job>,
}

impl SurpriseStage {
    /// The observed points and the real future of window `seq`, if both have arrived.
    fn future_of(
        &self,
        vehicle: &str,
        seq: u64,
        t_last_ns: i64,
    ) -> Option<([Point; HORIZON], [Point; HORIZON])> {
        let of = self.windows.get(vehicle)?;
        let w = of.get(&seq).filter(|w| w.t_last_ns == t_last_ns)?;
        let later = of
            .get(&(seq + HORIZON as u64))
            .filter(|l| holds_future_of(l, w))?;
        Some((w.points, later.points))
    }

    fn judge(
        &mut self,
        io: &mut Io,
        p: Prediction,
        obs: [Point; HORIZON],
        truth: [Point; HORIZON],
    ) {
        let Some(samples) = p.samples.as_deref() else {
            io.drop_msg(
                "no_samples",
                format!("{} window {} ({})", p.vehicle, p.window_seq, p.model),
            );
            return;
        };
        if samples.len() != self.table.samples {
            io.drop_msg(
                "samples_mismatch",
                format!(
                    "{} window {}: {} samples, the references were made with {}",
                    p.vehicle,
                    p.window_seq,
                    samples.len(),
                    self.table.samples
                ),
            );
            return;
        }
        let energy = energy_ratio(samples, &truth).unwrap_or(f64::NAN);
        self.batch.push(Job {
            prediction: p,
            obs,
            truth,
            energy,
        });
    }

    fn add_prediction(&mut self, io: &mut Io, p: Prediction) {
        if let Some((obs, truth)) = self.future_of(&p.vehicle, p.window_seq, p.t_last_ns) {
            self.judge(io, p, obs, truth);
            return;
        }
        while self.waiting.len() >= self.cfg.max_pending {
            let Some(k) = self.order.pop_front() else {
                break;
            };
            if let Some(old) = self.waiting.remove(&k) {
                io.drop_msg(
                    "future_missing",
                    format!(
                        "{} window {}: evicted before its future came",
                        old.vehicle, old.window_seq
                    ),
                );
            }
        }
        let key = (p.vehicle.clone(), p.window_seq);
        self.order.push_back(key.clone());
        self.waiting.insert(key, p);
    }

    fn add_window(&mut self, io: &mut Io, w: Window) {
        let vehicle = w.vehicle.clone();
        let seq = w.seq;
        let of = self.windows.entry(vehicle.clone()).or_default();
        if of.insert(seq, w).is_none() {
            self.window_order.push_back((vehicle.clone(), seq));
        }
        while self.window_order.len() > self.cfg.max_windows {
            let Some((v, s)) = self.window_order.pop_front() else {
                break;
            };
            if let Some(of) = self.windows.get_mut(&v) {
                of.remove(&s);
                if of.is_empty() {
                    self.windows.remove(&v);
                }
            }
        }
        // This window is a waiting prediction's own (it came late), or the future of one.
        let mut ready = vec![seq];
        if let Some(s) = seq.checked_sub(HORIZON as u64) {
            ready.push(s);
        }
        for s in ready {
            let k = (vehicle.clone(), s);
            let Some(p) = self.waiting.get(&k) else {
                continue;
            };
            if let Some((obs, truth)) = self.future_of(&vehicle, s, p.t_last_ns)
                && let Some(p) = self.waiting.remove(&k)
            {
                self.judge(io, p, obs, truth);
            }
        }
        if self.order.len() > 2 * self.waiting.len() + 1024 {
            self.order.retain(|k| self.waiting.contains_key(k));
        }
    }

    fn flush(&mut self, io: &mut Io) -> Result<(), ComponentError> {
        if self.batch.is_empty() {
            return Ok(());
        }
        let jobs = std::mem::take(&mut self.batch);
        let scores = self.model.score(jobs.iter().map(|j| (&j.obs, &j.truth)))?;
        for (j, d) in jobs.into_iter().zip(scores) {
            let energy_p = self.table.energy.p_value(j.energy);
            let discriminator_p = self.table.discriminator.p_value(d);
            let p_value = match self.score {
                ScoreKind::Energy => energy_p,
                ScoreKind::Discriminator => discriminator_p,
            };
            if p_value >= self.cfg.alpha {
                continue;
            }
            let p = j.prediction;
            let alert = Alert {
                site: p.site,
                vehicle: p.vehicle,
                model: p.model,
                model_version: p.model_version,
                window_seq: p.window_seq,
                t_last_ns: p.t_last_ns,
                dt: p.dt,
                score: self.score.name().to_string(),
                p_value,
                alpha: self.cfg.alpha,
                energy: j.energy,
                energy_p,
                discriminator: d,
                discriminator_p,
                window_created_ns: p.window_created_ns,
                alerted_ns: now_ns(),
            };
            io.publish(&alert.vehicle.clone(), &alert)?;
        }
        Ok(())
    }
}

impl Component for SurpriseStage {
    fn run(mut self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        let mut timer = BatchTimer::new(self.cfg.max_wait_ms);
        loop {
            match io.recv_until(timer.deadline(self.batch.len())) {
                Recv::Msg(m) => {
                    match io.input_topic(m.input).cloned() {
                        Some(Topic::Window) => {
                            if let Some(w) = io.decode::<Window>(m.payload) {
                                self.add_window(io, w);
                            }
                        }
                        Some(Topic::Prediction { .. }) => {
                            if let Some(p) = io.decode::<Prediction>(m.payload) {
                                self.add_prediction(io, p);
                            }
                        }
                        _ => {}
                    }
                    if self.batch.len() >= self.cfg.max_batch {
                        self.flush(io)?;
                    }
                }
                Recv::Timeout => self.flush(io)?,
                Recv::End => {
                    self.flush(io)?;
                    // What still waits is a track's last second: it has no future to judge.
                    tracing::debug!(
                        waiting = self.waiting.len(),
                        "no future for the last windows"
                    );
                    return Ok(());
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    use super::*;
    use crate::component::UpstreamDt;
    use crate::component::harness::{cx, drive};
    use crate::core::msg::AnyMessage;
    use crate::core::surprise::{Reference, Tail};
    use crate::predict::surprise_table::FORMAT;

    const DT_NS: i64 = 100_000_000;

    /// Window `seq` of one straight descent: its points are grid points seq..seq+9.
    fn window(seq: u64) -> Window {
        Window {
            site: "t".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            dt: 0.1,
            max_gap: 0.5,
            points: std::array::from_fn(|k| {
                let i = (seq as usize + k) as f64;
                [0.3 - 0.01 * i, 0.0, 1.5 - 0.01 * i]
            }),
            t_last_ns: (seq as i64 + 9) * DT_NS,
            seq,
            track: 0,
            created_ns: 11,
        }
    }

    /// A prediction of window `seq` whose `k` samples scatter 1 cm around the real future, or
    /// sit `shift` metres beside it.
    fn prediction(seq: u64, k: usize, shift: f64) -> Prediction {
        let w = window(seq);
        let future = window(seq + HORIZON as u64).points;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seq);
        let samples: Vec<[Point; HORIZON]> = (0..k)
            .map(|_| {
                std::array::from_fn(|t| {
                    std::array::from_fn(|a| {
                        let n: f64 = StandardNormal.sample(&mut rng);
                        future[t][a] + 0.01 * n + if a == 1 { shift } else { 0.0 }
                    })
                })
            })
            .collect();
        Prediction {
            site: "t".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            model: "gan".into(),
            model_version: "test".into(),
            window_seq: seq,
            t_last_ns: w.t_last_ns,
            dt: 0.1,
            points: crate::core::trajectory::mean_of(&samples),
            samples: (k > 0).then_some(samples),
            cov: None,
            window_created_ns: w.created_ns,
            predicted_ns: 0,
        }
    }

    /// A model directory: the demo GAN's discriminator beside references in which an energy
    /// ratio above 1.5 is rarer than 1 in 100 and every discriminator logit is normal.
    fn model_dir() -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/gan-demo");
        std::fs::copy(
            root.join("discriminator.onnx"),
            dir.path().join("discriminator.onnx"),
        )
        .unwrap();
        let energy: Vec<f64> = (0..1000).map(|i| 0.5 + i as f64 / 1000.0).collect();
        let disc: Vec<f64> = (0..1000).map(|i| -50.0 + i as f64 / 10.0).collect();
        SurpriseFile {
            format: FORMAT.into(),
            samples: 20,
            dt: 0.1,
            default_score: ScoreKind::Energy,
            energy: Reference::fit(&energy, Tail::High).unwrap(),
            discriminator: Reference::fit(&disc, Tail::Low).unwrap(),
            data: vec![],
            flights: vec![],
            windows: 1000,
        }
        .save(dir.path())
        .unwrap();
        dir
    }

    fn run(predictions_first: bool) -> crate::component::harness::Driven {
        let dir = model_dir();
        let cfg: SurpriseConfig = toml::from_str(&format!(
            "model = {:?}\nmax_batch = 4",
            dir.path().display().to_string()
        ))
        .unwrap();
        let inputs = [
            Topic::Window,
            Topic::Prediction {
                model: "gan".into(),
            },
        ];
        let cx = cx(
            Path::new("."),
            "surprise",
            &inputs,
            Some(&Topic::Alert),
            UpstreamDt::Known(0.1),
        );
        let stage = cfg.build(&cx).expect("build");
        let windows: Vec<(String, AnyMessage)> = (0..40)
            .map(|s| ("v".to_string(), AnyMessage::Window(window(s))))
            .collect();
        // Windows 0..30 predicted; 20's samples are 0.5 m off; 25 has none, 26 has 5.
        let preds: Vec<(String, AnyMessage)> = (0..30)
            .map(|s| {
                let p = match s {
                    20 => prediction(s, 20, 0.5),
                    25 => prediction(s, 0, 0.0),
                    26 => prediction(s, 5, 0.0),
                    _ => prediction(s, 20, 0.0),
                };
                ("v".to_string(), AnyMessage::Prediction(p))
            })
            .collect();
        let all = if predictions_first {
            vec![(inputs[1].clone(), preds), (inputs[0].clone(), windows)]
        } else {
            vec![(inputs[0].clone(), windows), (inputs[1].clone(), preds)]
        };
        let d = drive(Box::new(stage), "t", &all, Some(&Topic::Alert), 4).unwrap();
        d.assert_ran();
        d
    }

    /// Through ONNX Runtime, in either arrival order (predictions long after their windows, as
    /// from a model lagging a full-speed replay, or before them): only the window whose samples
    /// missed its real future alerts, with both scores; a prediction without samples, or with
    /// another count than the references were made with, is a named drop.
    #[test]
    fn alerts_only_on_the_future_the_samples_missed() {
        for predictions_first in [false, true] {
            let d = run(predictions_first);
            let alerts: Vec<Alert> = d.messages();
            let seqs: Vec<u64> = alerts.iter().map(|a| a.window_seq).collect();
            assert_eq!(seqs, [20], "predictions first: {predictions_first}");
            let a = &alerts[0];
            assert_eq!(a.score, "energy");
            assert!(a.p_value < a.alpha && a.energy > 10.0, "{a:?}");
            assert_eq!(a.energy_p, a.p_value);
            assert!(a.discriminator.is_finite() && a.discriminator_p > 0.0);
            assert_eq!(d.counters.dropped.get("no_samples"), Some(&1));
            assert_eq!(d.counters.dropped.get("samples_mismatch"), Some(&1));
        }
    }

    #[test]
    fn a_missing_reference_file_and_bad_inputs_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let cfg: SurpriseConfig =
            toml::from_str(&format!("model = {:?}", dir.path().display().to_string())).unwrap();
        let inputs = [
            Topic::Window,
            Topic::Prediction {
                model: "gan".into(),
            },
        ];
        let e = cfg
            .build(&cx(
                Path::new("."),
                "surprise",
                &inputs,
                Some(&Topic::Alert),
                UpstreamDt::Known(0.1),
            ))
            .err()
            .expect("refused");
        assert!(e.to_string().contains("touchdown fit surprise"), "{e}");
        let e = cfg
            .build(&cx(
                Path::new("."),
                "surprise",
                &inputs[..1],
                Some(&Topic::Alert),
                UpstreamDt::Known(0.1),
            ))
            .err()
            .expect("refused");
        assert!(e.to_string().contains("prediction/<model>"), "{e}");
        let bad: SurpriseConfig = toml::from_str("model = \"x\"\nalpha = 1.5").unwrap();
        assert_eq!(bad.problems().len(), 1);
    }
}
