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
use std::time::{Duration, Instant};

use serde::Deserialize;
use tracing::info;

use crate::bus::Topic;
use crate::component::{BuildError, Component, ComponentError};
use crate::gan::Discriminator;
use crate::msg::{HORIZON, Message, Point, Prediction, Score, Window, now_ns};
use crate::pipeline::BuildCx;
use crate::resample::secs_to_ns;
use crate::runtime::{Io, Recv};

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

impl ScoreConfig {
    pub fn problems(&self, cx: &crate::pipeline::CheckCx) -> Vec<String> {
        let mut out = Vec::new();
        let f = cx.resolve(&self.model).join("discriminator.onnx");
        if !f.is_file() {
            out.push(format!("{} does not exist", f.display()));
        }
        if self.max_batch == 0 || self.max_windows == 0 || self.max_pending == 0 {
            out.push("max_batch, max_windows and max_pending must be >= 1".into());
        }
        out
    }

    pub fn build(&self, cx: &BuildCx) -> Result<ScoreStage, BuildError> {
        if cx.entry.inputs.first() != Some(&Topic::Window) {
            return Err(BuildError::Invalid(
                "score needs \"window\" as its first input".into(),
            ));
        }
        let dir = cx.resolve(&self.model);
        let model = Discriminator::open(&dir).map_err(|e| BuildError::Invalid(e.to_string()))?;
        info!(model = %model.model.path.display(), "discriminator loaded");
        Ok(ScoreStage {
            cfg: self.clone(),
            model,
            models: cx.entry.inputs.len() - 1,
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
        // The real future of window s is window s+10, if it is on the same track (10 dt later).
        if self.cfg.truth && w.seq >= HORIZON as u64 {
            let old = per
                .get(&(w.seq - HORIZON as u64))
                .filter(|old| old.t_last_ns + secs_to_ns(old.dt) * HORIZON as i64 == w.t_last_ns);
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
            if self.pending.len() >= self.cfg.max_pending {
                if let Some(old) = self.pending.pop_front() {
                    io.drop_msg(
                        "window_missing",
                        format!("{} window {} ({})", old.vehicle, old.window_seq, old.model),
                    );
                }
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
            .score(jobs.iter().map(|j| (&j.window.points, &j.future)))
            .map_err(|e| ComponentError::Failed(e.to_string()))?;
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
        let wait = Duration::from_secs_f64(self.cfg.max_wait_ms.max(0.0) / 1e3);
        let mut first_at = Instant::now();
        loop {
            let deadline = if self.batch.is_empty() {
                Instant::now() + Duration::from_secs(3600)
            } else {
                first_at + wait
            };
            let was_empty = self.batch.is_empty();
            match io.recv_until(deadline) {
                Recv::Msg(m) => {
                    match io.input_topic(m.input).cloned() {
                        Some(Topic::Window) => match Window::decode(&m.payload) {
                            Ok(w) => {
                                self.add_window(w, io);
                                if !self.pending.is_empty() {
                                    self.release();
                                }
                            }
                            Err(e) => io.drop_msg("malformed", e),
                        },
                        Some(Topic::Prediction { .. }) => match Prediction::decode(&m.payload) {
                            Ok(p) => self.add_prediction(p, io),
                            Err(e) => io.drop_msg("malformed", e),
                        },
                        _ => {}
                    }
                    if was_empty && !self.batch.is_empty() {
                        first_at = Instant::now();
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
