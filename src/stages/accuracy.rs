//! Stage `accuracy`: each model's per-point error as the run goes, from the judgements of
//! stage `error` (inputs: any `error/<model>` topics).
//!
//! Every `every` seconds, and once more at the end of input, it publishes on `accuracy`
//! (`touchdown/<site>/accuracy/<model>`) two [`Accuracy`] figures per model that has been
//! judged: `since_start`, over every judgement so far (what `touchdown report` finds in the
//! same run's Parquet), and `recent`, over the last `recent` seconds, kept as one-second
//! buckets so that its memory does not grow with the traffic.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use serde::Deserialize;

use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io, Recv};
use crate::core::msg::{Accuracy, HORIZON, Outcome, PredictionError, now_ns};

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccuracyConfig {
    /// Seconds between figures.
    #[serde(default = "default_every")]
    pub every: f64,
    /// Seconds the `recent` figure covers.
    #[serde(default = "default_recent")]
    pub recent: f64,
}

fn default_every() -> f64 {
    5.0
}
fn default_recent() -> f64 {
    600.0
}

impl Spec for AccuracyConfig {
    fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        if !(self.every > 0.0 && self.every.is_finite()) {
            out.push(format!("every = {} must be > 0", self.every));
        }
        if !(self.recent >= 1.0 && self.recent.is_finite()) {
            out.push(format!("recent = {} must be >= 1 (seconds)", self.recent));
        }
        out
    }

    fn accepts(&self, t: &Topic) -> bool {
        matches!(t, Topic::Error { .. })
    }

    fn emits(&self, t: &Topic) -> bool {
        *t == Topic::Accuracy
    }

    fn joins(&self) -> bool {
        true
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for AccuracyConfig {
    const TYPE: &'static str = "accuracy";
    const ROLE: Role = Role::Stage;
}

impl AccuracyConfig {
    pub fn build(&self, cx: &BuildCx) -> Result<AccuracyStage, BuildError> {
        if cx.inputs.is_empty() || !cx.inputs.iter().all(|t| matches!(t, Topic::Error { .. })) {
            return Err(BuildError::Inputs {
                type_name: cx.type_name.to_string(),
                want: "error/<model> topics",
            });
        }
        Ok(AccuracyStage {
            cfg: self.clone(),
            models: BTreeMap::new(),
        })
    }
}

/// Sums over a set of judgements.
#[derive(Debug, Clone, Default, PartialEq)]
struct Sums {
    predictions: u64,
    evaluated: u64,
    incomplete: u64,
    orphan: u64,
    errors: [f64; HORIZON],
}

impl Sums {
    fn add(&mut self, e: &PredictionError) {
        self.predictions += 1;
        match (e.outcome, e.errors) {
            (Outcome::Evaluated, Some(errs)) => {
                self.evaluated += 1;
                for (s, v) in self.errors.iter_mut().zip(errs) {
                    *s += v;
                }
            }
            (Outcome::Orphan, _) => self.orphan += 1,
            _ => self.incomplete += 1,
        }
    }

    fn merge(&mut self, o: &Sums) {
        self.predictions += o.predictions;
        self.evaluated += o.evaluated;
        self.incomplete += o.incomplete;
        self.orphan += o.orphan;
        for (s, v) in self.errors.iter_mut().zip(o.errors) {
            *s += v;
        }
    }

    fn figure(&self, site: &str, model: &str, span: &str, seconds: f64) -> Accuracy {
        let per_point = (self.evaluated > 0)
            .then(|| std::array::from_fn(|k| self.errors[k] / self.evaluated as f64));
        Accuracy {
            site: site.to_string(),
            model: model.to_string(),
            span: span.to_string(),
            seconds,
            predictions: self.predictions,
            evaluated: self.evaluated,
            incomplete: self.incomplete,
            orphan: self.orphan,
            ade: per_point.map(|p: [f64; HORIZON]| p.iter().sum::<f64>() / HORIZON as f64),
            per_point,
            at_ns: now_ns(),
        }
    }
}

/// One model's figures so far.
struct ModelSums {
    site: String,
    first: Instant,
    since_start: Sums,
    /// One bucket per second of arrival, oldest first.
    recent: VecDeque<(Instant, Sums)>,
    changed: bool,
}

pub struct AccuracyStage {
    cfg: AccuracyConfig,
    models: BTreeMap<String, ModelSums>,
}

impl AccuracyStage {
    fn add(&mut self, e: &PredictionError) {
        let now = Instant::now();
        let m = self
            .models
            .entry(e.model.clone())
            .or_insert_with(|| ModelSums {
                site: e.site.clone(),
                first: now,
                since_start: Sums::default(),
                recent: VecDeque::new(),
                changed: false,
            });
        m.since_start.add(e);
        match m.recent.back_mut() {
            Some((at, s)) if now.duration_since(*at) < Duration::from_secs(1) => s.add(e),
            _ => {
                let mut s = Sums::default();
                s.add(e);
                m.recent.push_back((now, s));
            }
        }
        m.changed = true;
    }

    fn publish(&mut self, io: &mut Io, all: bool) -> Result<(), ComponentError> {
        let window = Duration::from_secs_f64(self.cfg.recent);
        let now = Instant::now();
        for (model, m) in &mut self.models {
            while m
                .recent
                .front()
                .is_some_and(|(at, _)| now.duration_since(*at) > window)
            {
                m.recent.pop_front();
            }
            if !(m.changed || all) {
                continue;
            }
            m.changed = false;
            let mut recent = Sums::default();
            for (_, s) in &m.recent {
                recent.merge(s);
            }
            let since = now.duration_since(m.first).as_secs_f64();
            for fig in [
                m.since_start.figure(&m.site, model, "since_start", since),
                recent.figure(&m.site, model, "recent", self.cfg.recent),
            ] {
                io.publish(model, &fig)?;
            }
        }
        Ok(())
    }
}

impl Component for AccuracyStage {
    fn run(mut self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        let every = Duration::from_secs_f64(self.cfg.every);
        let mut next = Instant::now() + every;
        loop {
            match io.recv_until(next) {
                Recv::Msg(m) => {
                    if let Some(e) = io.decode::<PredictionError>(m.payload) {
                        self.add(&e);
                    }
                }
                Recv::Timeout => {}
                Recv::End => return self.publish(io, true),
            }
            if Instant::now() >= next {
                self.publish(io, false)?;
                next = Instant::now() + every;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn judged(outcome: Outcome, err: f64) -> PredictionError {
        PredictionError {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            model: "cv".into(),
            model_version: "cv-1".into(),
            window_seq: 0,
            t_last_ns: 0,
            dt: 0.1,
            outcome,
            errors: (outcome == Outcome::Evaluated)
                .then(|| std::array::from_fn(|k| err * (k + 1) as f64)),
            diffs: None,
            truth: None,
            window_created_ns: 0,
            predicted_ns: 0,
            judged_ns: 0,
        }
    }

    #[test]
    fn figures_are_means_of_the_evaluated_with_every_outcome_counted() {
        let mut s = Sums::default();
        for e in [
            judged(Outcome::Evaluated, 1.0),
            judged(Outcome::Evaluated, 3.0),
            judged(Outcome::Incomplete, 0.0),
            judged(Outcome::Orphan, 0.0),
        ] {
            s.add(&e);
        }
        let f = s.figure("s", "cv", "since_start", 1.0);
        assert_eq!(
            (f.predictions, f.evaluated, f.incomplete, f.orphan),
            (4, 2, 1, 1)
        );
        let pp = f.per_point.unwrap();
        assert_eq!(pp[0], 2.0);
        assert_eq!(pp[9], 20.0);
        assert_eq!(f.ade, Some(11.0));
        let none = Sums::default().figure("s", "cv", "recent", 600.0);
        assert_eq!((none.per_point, none.ade), (None, None));
        let mut merged = Sums::default();
        merged.merge(&s);
        merged.merge(&s);
        assert_eq!(merged.predictions, 8);
        assert_eq!(merged.errors[0], 2.0 * s.errors[0]);
    }

    /// Over the in-memory bus: two models' judgements on two inputs, and at the end of input
    /// one `since_start` and one `recent` figure per model, keyed by model, each the mean of
    /// that model's evaluated judgements; `every` longer than the run: only the final figures.
    #[test]
    fn publishes_each_models_figures_at_the_end_of_input() {
        use std::path::Path;

        use crate::component::UpstreamDt;
        use crate::component::harness::{cx, drive};
        use crate::core::msg::AnyMessage;

        let inputs = [
            Topic::Error { model: "cv".into() },
            Topic::Error {
                model: "gan".into(),
            },
        ];
        let cx = cx(
            Path::new("."),
            "accuracy",
            &inputs,
            Some(&Topic::Accuracy),
            UpstreamDt::None,
        );
        let cfg: AccuracyConfig = toml::from_str("every = 3600.0").unwrap();
        let stage = cfg.build(&cx).expect("build");
        let of = |model: &str, judged: Vec<PredictionError>| {
            judged
                .into_iter()
                .map(|mut e| {
                    e.model = model.to_string();
                    ("v".to_string(), AnyMessage::PredictionError(e))
                })
                .collect::<Vec<_>>()
        };
        let fed = [
            (
                inputs[0].clone(),
                of(
                    "cv",
                    vec![
                        judged(Outcome::Evaluated, 1.0),
                        judged(Outcome::Evaluated, 3.0),
                    ],
                ),
            ),
            (
                inputs[1].clone(),
                of(
                    "gan",
                    vec![
                        judged(Outcome::Evaluated, 0.5),
                        judged(Outcome::Orphan, 0.0),
                    ],
                ),
            ),
        ];
        let d = drive(Box::new(stage), "s", &fed, Some(&Topic::Accuracy), 4).unwrap();
        d.assert_ran();
        let keys: Vec<&str> = d.output.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(keys, ["cv", "cv", "gan", "gan"]);
        let figs = d.messages::<Accuracy>();
        let spans: Vec<(&str, &str, u64, u64, Option<f64>)> = figs
            .iter()
            .map(|f| {
                (
                    f.model.as_str(),
                    f.span.as_str(),
                    f.predictions,
                    f.evaluated,
                    f.ade,
                )
            })
            .collect();
        assert_eq!(
            spans,
            [
                ("cv", "since_start", 2, 2, Some(11.0)),
                ("cv", "recent", 2, 2, Some(11.0)),
                ("gan", "since_start", 2, 1, Some(2.75)),
                ("gan", "recent", 2, 1, Some(2.75)),
            ]
        );
        assert_eq!((d.counters.received, d.counters.sent), (4, 4));
    }
}
