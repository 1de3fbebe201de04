//! Stage `score`: the GAN's discriminator scores every prediction of every model, and the real
//! future once it has arrived, so an operator can see which flights it finds unusual.
//!
//! Inputs: the window topic and any prediction topics (`inputs = ["window", "prediction/cv",
//! …]`). A prediction is joined with its window (by vehicle and window seq; one that arrives
//! first waits, up to `max_pending`); the real future of window s is the points of window s+10
//! of the same track, so "truth" is scored as soon as that window exists. Trajectories are
//! batched (`max_batch`, `max_wait_ms`) into one discriminator run. Output: one `Score` per
//! (window, model) on `touchdown/<site>/score/<vehicle>`. End of input: scores what is batched;
//! predictions whose window never came are counted as `window_missing`.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::path::PathBuf;

use serde::Deserialize;
use tracing::info;

use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BatchTimer, BuildCx, BuildError, Component, ComponentError, Io, Recv};
use crate::core::future::holds_future_of;
use crate::core::msg::{HORIZON, Point, Prediction, Score, Window, now_ns};
use crate::predict::gan::Discriminator;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScoreConfig {
    /// GAN model directory holding discriminator.onnx; relative to the pipeline file.
    pub model: PathBuf,
    #[serde(default = "default_max_batch")]
    pub max_batch: usize,
    #[serde(default = "default_max_wait_ms")]
    pub max_wait_ms: f64,
    /// Windows kept waiting for their predictions, at most (the oldest is dropped beyond).
    #[serde(default = "default_keep")]
    pub max_windows: usize,
    /// Predictions waiting for their window, at most.
    #[serde(default = "default_pending")]
    pub max_pending: usize,
    /// Also score the real future of each window.
    #[serde(default = "yes")]
    pub truth: bool,
}

fn default_max_batch() -> usize {
    256
}
fn default_max_wait_ms() -> f64 {
    5.0
}
fn default_keep() -> usize {
    65_536
}
fn default_pending() -> usize {
    4096
}
fn yes() -> bool {
    true
}

impl Spec for ScoreConfig {
    fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.max_batch == 0 || self.max_windows == 0 || self.max_pending == 0 {
            out.push("max_batch, max_windows and max_pending must be >= 1".into());
        }
        out
    }

    fn accepts(&self, t: &Topic) -> bool {
        matches!(t, Topic::Window | Topic::Prediction { .. })
    }

    fn emits(&self, t: &Topic) -> bool {
        *t == Topic::Score
    }

    fn joins(&self) -> bool {
        true
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for ScoreConfig {
    const TYPE: &'static str = "score";
    const ROLE: Role = Role::Stage;
}

impl ScoreConfig {
    pub fn build(&self, cx: &BuildCx) -> Result<ScoreStage, BuildError> {
        if cx.inputs.first() != Some(&Topic::Window) {
            return Err(BuildError::FirstInput {
                type_name: cx.type_name.to_string(),
                want: "window",
            });
        }
        let dir = cx.resolve(&self.model);
        let model = Discriminator::open(&dir)?;
        info!(model = %model.model.path.display(), "discriminator loaded");
        Ok(ScoreStage {
            cfg: self.clone(),
            model,
            models: cx.inputs.len() - 1,
            recent: HashMap::new(),
            awaiting: HashMap::new(),
            order: VecDeque::new(),
            pending: VecDeque::new(),
            batch: Vec::new(),
        })
    }
}

/// One trajectory waiting to be scored.
struct Job {
    window: Window,
    model: String,
    future: [Point; HORIZON],
}

pub struct ScoreStage {
    cfg: ScoreConfig,
    model: Discriminator,
    /// Prediction inputs: how many predictions each window waits for.
    models: usize,
    /// The last windows of each vehicle, for the real future of the window 10 before.
    recent: HashMap<String, BTreeMap<u64, Window>>,
    /// Windows still waiting for predictions, with how many are still to come.
    awaiting: HashMap<(String, u64), (Window, usize)>,
    /// Arrival order of `awaiting`, oldest first (entries may already be gone).
    order: VecDeque<(String, u64)>,
    /// Predictions that came before their window.
    pending: VecDeque<Prediction>,
    batch: Vec<Job>,
}

impl ScoreStage {
    fn add_window(&mut self, w: Window, io: &mut Io) {
        let per = self.recent.entry(w.vehicle.clone()).or_default();
        if self.cfg.truth && w.seq >= HORIZON as u64 {
            let old = per
                .get(&(w.seq - HORIZON as u64))
                .filter(|old| holds_future_of(&w, old));
            if let Some(old) = old {
                self.batch.push(Job {
                    window: old.clone(),
                    model: "truth".into(),
                    future: w.points,
                });
            }
        }
        per.insert(w.seq, w.clone());
        while per.len() > HORIZON + 1 {
            per.pop_first();
        }
        if self.models == 0 {
            return;
        }
        let key = (w.vehicle.clone(), w.seq);
        self.order.push_back(key.clone());
        self.awaiting.insert(key, (w, self.models));
        while self.awaiting.len() > self.cfg.max_windows {
            let Some(k) = self.order.pop_front() else {
                break;
            };
            if let Some((w, left)) = self.awaiting.remove(&k) {
                io.drop_msg(
                    "window_evicted",
                    format!(
                        "{} window {}: {left} predictions never came",
                        w.vehicle, w.seq
                    ),
                );
            }
        }
        if self.order.len() > 2 * self.cfg.max_windows {
            self.order.retain(|k| self.awaiting.contains_key(k));
        }
    }

    /// Joins a prediction with its window; gives it back if the window is not there yet.
    fn join(&mut self, p: Prediction) -> Option<Prediction> {
        let key = (p.vehicle.clone(), p.window_seq);
        let Some((w, left)) = self
            .awaiting
            .get_mut(&key)
            .filter(|(w, _)| w.t_last_ns == p.t_last_ns)
        else {
            return Some(p);
        };
        self.batch.push(Job {
            window: w.clone(),
            model: p.model,
            future: p.points,
        });
        *left -= 1;
        if *left == 0 {
            self.awaiting.remove(&key);
        }
        None
    }

    fn add_prediction(&mut self, p: Prediction, io: &mut Io) {
        if let Some(p) = self.join(p) {
            if self.pending.len() >= self.cfg.max_pending
                && let Some(old) = self.pending.pop_front()
            {
                io.drop_msg(
                    "window_missing",
                    format!("{} window {} ({})", old.vehicle, old.window_seq, old.model),
                );
            }
            self.pending.push_back(p);
        }
    }

    /// Joins waiting predictions whose window has arrived.
    fn release(&mut self) {
        for p in std::mem::take(&mut self.pending) {
            if let Some(p) = self.join(p) {
                self.pending.push_back(p);
            }
        }
    }

    fn flush(&mut self, io: &mut Io) -> Result<(), ComponentError> {
        if self.batch.is_empty() {
            return Ok(());
        }
        let jobs = std::mem::take(&mut self.batch);
        let scores = self
            .model
            .score(jobs.iter().map(|j| (&j.window.points, &j.future)))?;
        let now = now_ns();
        for (j, s) in jobs.into_iter().zip(scores) {
            let msg = Score {
                site: j.window.site.clone(),
                vehicle: j.window.vehicle.clone(),
                model: j.model,
                scorer: self.model.version.clone(),
                window_seq: j.window.seq,
                t_last_ns: j.window.t_last_ns,
                score: s,
                window_created_ns: j.window.created_ns,
                scored_ns: now,
            };
            io.publish(&msg.vehicle.clone(), &msg)?;
        }
        Ok(())
    }
}

impl Component for ScoreStage {
    fn run(mut self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        let mut timer = BatchTimer::new(self.cfg.max_wait_ms);
        loop {
            match io.recv_until(timer.deadline(self.batch.len())) {
                Recv::Msg(m) => {
                    match io.input_topic(m.input).cloned() {
                        Some(Topic::Window) => match m.payload.decode::<Window>() {
                            Ok(w) => {
                                self.add_window(w, io);
                                if !self.pending.is_empty() {
                                    self.release();
                                }
                            }
                            Err(e) => io.drop_msg("malformed", e),
                        },
                        Some(Topic::Prediction { .. }) => match m.payload.decode::<Prediction>() {
                            Ok(p) => self.add_prediction(p, io),
                            Err(e) => io.drop_msg("malformed", e),
                        },
                        _ => {}
                    }
                    if self.batch.len() >= self.cfg.max_batch {
                        self.flush(io)?;
                    }
                }
                Recv::Timeout => self.flush(io)?,
                Recv::End => {
                    self.release();
                    self.flush(io)?;
                    for p in std::mem::take(&mut self.pending) {
                        io.drop_msg(
                            "window_missing",
                            format!("{} window {} ({})", p.vehicle, p.window_seq, p.model),
                        );
                    }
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
    use crate::component::UpstreamDt;
    use crate::component::harness::{cx, drive};
    use crate::core::msg::AnyMessage;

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
                [0.3 - 0.01 * i, 0.0, 1.5 - 0.04 * i]
            }),
            t_last_ns: (seq as i64 + 9) * DT_NS,
            seq,
            track: 0,
            created_ns: 11,
        }
    }

    fn prediction(seq: u64, model: &str) -> Prediction {
        let w = window(seq);
        Prediction {
            site: "t".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            model: model.into(),
            model_version: "test".into(),
            window_seq: seq,
            t_last_ns: w.t_last_ns,
            dt: 0.1,
            points: std::array::from_fn(|k| {
                [w.points[9][0], 0.0, w.points[9][2] - 0.01 * k as f64]
            }),
            samples: None,
            cov: None,
            window_created_ns: w.created_ns,
            predicted_ns: 0,
        }
    }

    /// Over the in-memory bus, through ONNX Runtime: each prediction is paired with its window
    /// (also when it arrives first), the real future of window s is window s+10's points, and
    /// every score is the discriminator's on that pair; a prediction whose window never comes is
    /// counted as `window_missing`.
    #[test]
    fn pairs_predictions_with_their_windows_and_the_real_future() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let cfg: ScoreConfig =
            toml::from_str("model = \"models/gan-demo\"\nmax_batch = 4").unwrap();
        let inputs = [Topic::Window, Topic::Prediction { model: "cv".into() }];
        let cx = cx(
            root,
            "score",
            &inputs,
            Some(&Topic::Score),
            UpstreamDt::Known(0.1),
        );
        let stage = cfg.build(&cx).expect("build");
        let windows: Vec<(String, AnyMessage)> = (0..14)
            .map(|s| ("v".to_string(), AnyMessage::Window(window(s))))
            .collect();
        // Predictions of windows 0..14 and one of a window that never comes (seq 50).
        let preds: Vec<(String, AnyMessage)> = (0..14)
            .chain([50])
            .map(|s| ("v".to_string(), AnyMessage::Prediction(prediction(s, "cv"))))
            .collect();
        // The harness feeds the predictions after the windows; the join does not care.
        let d = drive(
            Box::new(stage),
            "t",
            &[(inputs[0].clone(), windows), (inputs[1].clone(), preds)],
            Some(&Topic::Score),
            4,
        )
        .unwrap();
        d.assert_ran();
        let scores = d.messages::<Score>();
        let truth: Vec<u64> = scores
            .iter()
            .filter(|s| s.model == "truth")
            .map(|s| s.window_seq)
            .collect();
        let cv: Vec<u64> = scores
            .iter()
            .filter(|s| s.model == "cv")
            .map(|s| s.window_seq)
            .collect();
        assert_eq!(truth, [0, 1, 2, 3]); // windows 10..13 exist: the futures of 0..3
        let mut cv_sorted = cv.clone();
        cv_sorted.sort();
        assert_eq!(cv_sorted, (0..14).collect::<Vec<_>>());
        assert_eq!(d.counters.dropped.get("window_missing"), Some(&1));
        let mut disc = Discriminator::open(&root.join("models/gan-demo")).unwrap();
        for s in &scores {
            let w = window(s.window_seq);
            let future = if s.model == "truth" {
                window(s.window_seq + 10).points
            } else {
                prediction(s.window_seq, "cv").points
            };
            let want = disc.score([(&w.points, &future)].into_iter()).unwrap()[0];
            assert!(
                (s.score - want).abs() < 1e-6,
                "{} {}: {} vs {want}",
                s.model,
                s.window_seq,
                s.score
            );
            assert_eq!(s.window_created_ns, 11);
        }
    }

    #[test]
    fn score_needs_window_as_its_first_input() {
        let cfg: ScoreConfig = toml::from_str("model = \"models/gan-demo\"").unwrap();
        let inputs = [Topic::Prediction { model: "cv".into() }, Topic::Window];
        let cx = cx(
            Path::new(env!("CARGO_MANIFEST_DIR")),
            "score",
            &inputs,
            Some(&Topic::Score),
            UpstreamDt::None,
        );
        assert!(matches!(cfg.build(&cx), Err(BuildError::FirstInput { .. })));
    }
}
