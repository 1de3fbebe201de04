//! How well each model's conflict alerts match the truth of the recorded tracks
//! (`touchdown conflicts eval`).
//!
//! A model's alert on a pair is an episode: from its first `conflict` message at a level other
//! than `none` to the message at `none` (or the pair's last prediction). Against the truth
//! ([`crate::analysis::encounter::truth`], the same well-clear volume on the tracks themselves):
//! - a conflict is **reachable** when both vehicles had a prediction of the model before it
//!   began (one that began before is counted apart, as unreachable), and **caught** when an
//!   episode of its pair was open when it began; the **lead** is the time from the episode's
//!   start to the conflict's;
//! - an episode is a **false alert** when no conflict of its pair overlaps it or follows within
//!   the model's horizon (10 steps) of its end; false alerts are per vehicle-hour of track.
//!
//! Standard errors are over scenarios (the pairs a generated log holds are independent; every
//! vehicle of one scenario is one cluster). The curve re-drives the conflict stage's own state
//! machine ([`ConflictStage::update`]) on the recorded predictions, in vehicle-time order, with
//! one alert level at each probability (a sampled model) or the well-clear volume grown by a
//! buffer on DTHR and ZTHR (`cv`, as DAIDALUS trades misses for false alerts).

use std::collections::{BTreeMap, BTreeSet, HashMap};

use serde::Serialize;

use crate::analysis::encounter::TruthConflict;
use crate::core::msg::{Conflict, HORIZON, Prediction};
use crate::core::stats::{mean_se, quantile, ratio_se};
use crate::stages::conflict::{ConflictConfig, ConflictStage, Level};

const NONE: &str = "none";

/// One model's figures at one operating point.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Score {
    pub model: String,
    /// The knob of a curve point (`p_alert` or `buffer`) and its value; empty for the live
    /// record's figures.
    pub knob: String,
    pub value: f64,
    pub conflicts: usize,
    pub reachable: usize,
    pub unreachable: usize,
    pub caught: usize,
    pub recall: f64,
    pub recall_se: f64,
    pub lead_median: Option<f64>,
    pub lead_p10: Option<f64>,
    pub lead_mean: f64,
    pub lead_se: f64,
    pub alerts: usize,
    pub false_alerts: usize,
    pub false_per_hour: f64,
    pub false_per_hour_se: f64,
    /// Seconds of alert with no conflict of the pair under way or due within the horizon
    /// (an alert that lasts is counted for as long as it lasts; unlike counts of episodes,
    /// this never falls as alerts grow), per vehicle-hour.
    pub false_seconds_per_hour: f64,
    /// Conflicts that were reachable and not caught: `a/b@start`.
    pub missed: Vec<String>,
    /// Per scenario, caught and false alerts (for paired differences).
    #[serde(skip)]
    pub per_scenario: BTreeMap<String, (f64, f64)>,
}

/// A model's paired difference from `cv`, per scenario: mean ± standard error.
#[derive(Debug, Clone, Serialize)]
pub struct Paired {
    pub model: String,
    pub caught: (f64, f64),
    pub false_alerts: (f64, f64),
}

#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    pub vehicles: usize,
    pub vehicle_hours: f64,
    pub scenarios: usize,
    pub truth_conflicts: usize,
    pub live: Vec<Score>,
    pub paired: Vec<Paired>,
    pub curve: Vec<Score>,
}

/// What a record holds about one model, by vehicle: first and last prediction (vehicle time, s).
#[derive(Default)]
struct Spans {
    first: HashMap<String, f64>,
    last: HashMap<String, f64>,
}

fn spans(predictions: &[Prediction]) -> BTreeMap<String, Spans> {
    let mut out: BTreeMap<String, Spans> = BTreeMap::new();
    for p in predictions {
        let t = p.t_last_ns as f64 * 1e-9;
        let s = out.entry(p.model.clone()).or_default();
        let f = s.first.entry(p.vehicle.clone()).or_insert(t);
        *f = f.min(t);
        let l = s.last.entry(p.vehicle.clone()).or_insert(t);
        *l = l.max(t);
    }
    out
}

/// Alert episodes per pair, `[start, end]` in vehicle time (s), from conflict messages of one
/// model in the order they were assessed.
fn episodes(conflicts: &[&Conflict], spans: &Spans) -> BTreeMap<(String, String), Vec<(f64, f64)>> {
    let mut by_pair: BTreeMap<(String, String), Vec<&Conflict>> = BTreeMap::new();
    for c in conflicts {
        by_pair
            .entry((c.vehicle_a.clone(), c.vehicle_b.clone()))
            .or_default()
            .push(c);
    }
    let mut out = BTreeMap::new();
    for (pair, mut msgs) in by_pair {
        msgs.sort_by_key(|c| c.t_ns);
        let mut eps = Vec::new();
        let mut open: Option<f64> = None;
        for c in msgs {
            let t = c.t_ns as f64 * 1e-9;
            match (open, c.level == NONE) {
                (None, false) => open = Some(t),
                (Some(b), true) => {
                    eps.push((b, t));
                    open = None;
                }
                _ => {}
            }
        }
        if let Some(b) = open {
            let last = |v: &str| spans.last.get(v).copied().unwrap_or(b);
            eps.push((b, last(&pair.0).min(last(&pair.1)).max(b)));
        }
        out.insert(pair, eps);
    }
    out
}

/// The truth and the record's context that every score shares.
pub struct Context<'a> {
    pub truth: &'a [TruthConflict],
    /// Each vehicle's scenario (the independent unit of the standard errors).
    pub scenario_of: &'a dyn Fn(&str) -> String,
    /// Hours of track per scenario.
    pub hours: BTreeMap<String, f64>,
}

fn score_episodes(
    model: &str,
    eps: &BTreeMap<(String, String), Vec<(f64, f64)>>,
    spans: &Spans,
    horizon: f64,
    cx: &Context,
) -> Score {
    // Per scenario: reachable, caught, false alerts.
    let mut per: BTreeMap<String, (f64, f64, f64)> = cx
        .hours
        .keys()
        .map(|k| (k.clone(), (0.0, 0.0, 0.0)))
        .collect();
    let mut s = Score {
        model: model.to_string(),
        conflicts: cx.truth.len(),
        ..Score::default()
    };
    let mut leads = Vec::new();
    for c in cx.truth {
        let first = |v: &str| spans.first.get(v).copied().unwrap_or(f64::INFINITY);
        if first(&c.a).max(first(&c.b)) >= c.start {
            s.unreachable += 1;
            continue;
        }
        s.reachable += 1;
        let cell = per.entry((cx.scenario_of)(&c.a)).or_default();
        cell.0 += 1.0;
        let open = eps
            .get(&(c.a.clone(), c.b.clone()))
            .and_then(|e| e.iter().find(|(b, e)| *b <= c.start && c.start <= *e));
        match open {
            Some((b, _)) => {
                s.caught += 1;
                cell.1 += 1.0;
                leads.push(c.start - b);
            }
            None => s.missed.push(format!("{}/{}@{:.2}", c.a, c.b, c.start)),
        }
    }
    let mut false_seconds = 0.0;
    for ((a, b), list) in eps {
        // Where an alert of this pair is right: from a horizon before each conflict to its end.
        let mut right: Vec<(f64, f64)> = cx
            .truth
            .iter()
            .filter(|c| &c.a == a && &c.b == b)
            .map(|c| (c.start - horizon, c.end))
            .collect();
        right.sort_by(|x, y| x.0.total_cmp(&y.0));
        // Merged, so that two conflicts close together do not cover an alert's second twice.
        let mut merged: Vec<(f64, f64)> = Vec::new();
        for (lo, hi) in right {
            match merged.last_mut() {
                Some(last) if lo <= last.1 => last.1 = last.1.max(hi),
                _ => merged.push((lo, hi)),
            }
        }
        for (start, end) in list {
            let covered: f64 = merged
                .iter()
                .map(|(lo, hi)| (end.min(*hi) - start.max(*lo)).max(0.0))
                .sum();
            false_seconds += (end - start - covered).max(0.0);
            s.alerts += 1;
            // Real when a conflict of the pair overlaps it or begins within the horizon after.
            let real = merged.iter().any(|(lo, hi)| hi >= start && lo <= end);
            if !real {
                s.false_alerts += 1;
                per.entry((cx.scenario_of)(a)).or_default().2 += 1.0;
            }
        }
    }
    s.recall = if s.reachable > 0 {
        s.caught as f64 / s.reachable as f64
    } else {
        f64::NAN
    };
    // Scenarios without a reachable conflict say nothing of recall.
    let groups: Vec<(f64, f64)> = per
        .values()
        .filter(|v| v.0 > 0.0)
        .map(|v| (v.0, v.1))
        .collect();
    s.recall_se = ratio_se(&groups);
    let hours: f64 = cx.hours.values().sum();
    s.false_per_hour = s.false_alerts as f64 / hours;
    let fgroups: Vec<(f64, f64)> = per
        .iter()
        .map(|(k, v)| (cx.hours.get(k).copied().unwrap_or(0.0), v.2))
        .collect();
    s.false_per_hour_se = ratio_se(&fgroups);
    s.false_seconds_per_hour = false_seconds / hours;
    (s.lead_mean, s.lead_se) = mean_se(&leads);
    s.lead_median = quantile(&mut leads.clone(), 0.5);
    s.lead_p10 = quantile(&mut leads, 0.1);
    s.per_scenario = per.into_iter().map(|(k, v)| (k, (v.1, v.2))).collect();
    s
}

/// Re-drives the conflict stage with `cfg` on one model's predictions, in vehicle-time order.
fn redrive(cfg: &ConflictConfig, site: &str, predictions: &[&Prediction]) -> Vec<Conflict> {
    let mut stage = ConflictStage::new(cfg.clone(), site);
    let mut out = Vec::new();
    for p in predictions {
        out.extend(stage.update((*p).clone()).conflicts);
    }
    out
}

/// The curve's probabilities (sampled models) and DTHR/ZTHR buffers (`cv`, a share of each).
pub const P_ALERTS: [f64; 6] = [0.05, 0.1, 0.2, 0.35, 0.5, 0.8];
pub const BUFFERS: [f64; 5] = [0.0, 0.25, 0.5, 1.0, 2.0];

/// Scores the record (`predictions` and the `conflicts` the pipeline sent) against `cx`'s
/// truth; with `curve`, also re-drives the stage over each knob.
pub fn evaluate(
    cfg: &ConflictConfig,
    predictions: &[Prediction],
    conflicts: &[Conflict],
    cx: &Context,
    curve: bool,
) -> Evaluation {
    let spans = spans(predictions);
    let mut models: Vec<String> = spans.keys().cloned().collect();
    // cv (the DAIDALUS baseline) first.
    models.sort_by_key(|m| (m != "cv", m.clone()));
    let mut live = Vec::new();
    let mut points = Vec::new();
    for m in &models {
        let sp = &spans[m];
        let dt = predictions
            .iter()
            .find(|p| &p.model == m)
            .map(|p| p.dt)
            .unwrap_or(0.1);
        let horizon = HORIZON as f64 * dt;
        let mine: Vec<&Conflict> = conflicts.iter().filter(|c| &c.model == m).collect();
        live.push(score_episodes(m, &episodes(&mine, sp), sp, horizon, cx));
        if !curve {
            continue;
        }
        let mut preds: Vec<&Prediction> = predictions.iter().filter(|p| &p.model == m).collect();
        preds.sort_by(|a, b| (a.t_last_ns, &a.vehicle).cmp(&(b.t_last_ns, &b.vehicle)));
        let site = preds.first().map(|p| p.site.clone()).unwrap_or_default();
        let knobs: Vec<(&str, f64, ConflictConfig)> = if m == "cv" {
            BUFFERS
                .iter()
                .map(|&f| {
                    let mut c = cfg.clone();
                    c.dthr *= 1.0 + f;
                    c.zthr *= 1.0 + f;
                    c.cull_distance = c.cull_distance.max(c.dthr);
                    c.levels = vec![Level {
                        name: "alert".into(),
                        probability: 1.0,
                        within: c.lookahead,
                    }];
                    ("buffer", f, c)
                })
                .collect()
        } else {
            P_ALERTS
                .iter()
                .map(|&p| {
                    let mut c = cfg.clone();
                    c.p_alert = p;
                    c.levels = vec![Level {
                        name: "alert".into(),
                        probability: p,
                        within: horizon,
                    }];
                    ("p_alert", p, c)
                })
                .collect()
        };
        for (knob, value, c) in knobs {
            let sent = redrive(&c, &site, &preds);
            let refs: Vec<&Conflict> = sent.iter().collect();
            let mut s = score_episodes(m, &episodes(&refs, sp), sp, horizon, cx);
            s.knob = knob.to_string();
            s.value = value;
            points.push(s);
        }
    }
    let paired = match live.iter().find(|s| s.model == "cv") {
        None => Vec::new(),
        Some(cv) => live
            .iter()
            .filter(|s| s.model != "cv")
            .map(|s| {
                let keys: BTreeSet<&String> = s.per_scenario.keys().collect();
                let diff = |i: usize| -> Vec<f64> {
                    keys.iter()
                        .map(|k| {
                            let a = s.per_scenario[*k];
                            let b = cv.per_scenario.get(*k).copied().unwrap_or((0.0, 0.0));
                            if i == 0 { a.0 - b.0 } else { a.1 - b.1 }
                        })
                        .collect()
                };
                Paired {
                    model: s.model.clone(),
                    caught: mean_se(&diff(0)),
                    false_alerts: mean_se(&diff(1)),
                }
            })
            .collect(),
    };
    Evaluation {
        vehicles: spans
            .values()
            .flat_map(|s| s.first.keys())
            .collect::<BTreeSet<_>>()
            .len(),
        vehicle_hours: cx.hours.values().sum(),
        scenarios: cx.hours.len(),
        truth_conflicts: cx.truth.len(),
        live,
        paired,
        curve: points,
    }
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.2}")).unwrap_or_else(|| "–".into())
}

/// The evaluation as markdown tables.
pub fn markdown(e: &Evaluation) -> String {
    let mut out = format!(
        "{} conflicts in the truth, {} scenarios, {} vehicles, {:.3} vehicle-hours\n\n",
        e.truth_conflicts, e.scenarios, e.vehicles, e.vehicle_hours
    );
    out.push_str("| model | caught / reachable | recall ± SE | unreachable | lead median (s) | lead p10 | lead mean ± SE | alerts | false | false / h ± SE | false alert s / h |\n|---|---|---|---|---|---|---|---|---|---|---|\n");
    for s in &e.live {
        out.push_str(&format!(
            "| {} | {}/{} | {:.3} ± {:.3} | {} | {} | {} | {:.2} ± {:.2} | {} | {} | {:.1} ± {:.1} | {:.0} |\n",
            s.model,
            s.caught,
            s.reachable,
            s.recall,
            s.recall_se,
            s.unreachable,
            opt(s.lead_median),
            opt(s.lead_p10),
            s.lead_mean,
            s.lead_se,
            s.alerts,
            s.false_alerts,
            s.false_per_hour,
            s.false_per_hour_se,
            s.false_seconds_per_hour
        ));
    }
    if !e.paired.is_empty() {
        out.push_str("\nPaired against cv, per scenario (mean ± SE):\n\n| model | caught | false alerts |\n|---|---|---|\n");
        for p in &e.paired {
            out.push_str(&format!(
                "| {} | {:+.3} ± {:.3} | {:+.3} ± {:.3} |\n",
                p.model, p.caught.0, p.caught.1, p.false_alerts.0, p.false_alerts.1
            ));
        }
    }
    for s in &e.live {
        if !s.missed.is_empty() {
            out.push_str(&format!("\n{} missed: {}\n", s.model, s.missed.join(", ")));
        }
    }
    if !e.curve.is_empty() {
        out.push_str("\nThe curve (the stage re-driven on the recorded predictions):\n\n| model | knob | value | caught / reachable | recall | lead median (s) | false | false / h | false alert s / h |\n|---|---|---|---|---|---|---|---|---|\n");
        for s in &e.curve {
            out.push_str(&format!(
                "| {} | {} | {} | {}/{} | {:.3} | {} | {} | {:.1} | {:.0} |\n",
                s.model,
                s.knob,
                s.value,
                s.caught,
                s.reachable,
                s.recall,
                opt(s.lead_median),
                s.false_alerts,
                s.false_per_hour,
                s.false_seconds_per_hour
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::msg::Point;

    fn conflict(a: &str, b: &str, t: f64, level: &str) -> Conflict {
        Conflict {
            site: "t".into(),
            vehicle_a: a.into(),
            vehicle_b: b.into(),
            model: "gan".into(),
            t_ns: (t * 1e9) as i64,
            dt: 0.3,
            probability: 0.0,
            probability_se: 0.0,
            per_step: None,
            t_violation_ns: None,
            level: level.into(),
            assessed_ns: 0,
        }
    }

    fn prediction(v: &str, t: f64) -> Prediction {
        let p: Point = [0.0; 3];
        Prediction {
            site: "t".into(),
            vehicle: v.into(),
            frame: "site-enu".into(),
            model: "gan".into(),
            model_version: "x".into(),
            window_seq: 0,
            t_last_ns: (t * 1e9) as i64,
            dt: 0.3,
            points: [p; HORIZON],
            samples: None,
            cov: None,
            window_created_ns: 0,
            predicted_ns: 0,
        }
    }

    fn truth(a: &str, b: &str, start: f64, end: f64) -> TruthConflict {
        TruthConflict {
            a: a.into(),
            b: b.into(),
            start,
            end,
            min_horizontal: 0.1,
        }
    }

    /// Hand-counted: scenario s0's conflict at 10 s caught by an episode from 8.5 s (lead 1.5);
    /// s1's at 10 s missed (its episode ended before); s2's began before its vehicles had any
    /// prediction (unreachable); s3 has no conflict and one alert (false), and s1's early
    /// episode is false too (it ended more than the horizon before the conflict).
    #[test]
    fn scoring_counts_caught_missed_unreachable_and_false_by_hand() {
        let mut preds = Vec::new();
        for s in ["s0", "s1", "s3"] {
            for v in ["a", "b"] {
                preds.push(prediction(&format!("{s}{v}"), 2.0));
                preds.push(prediction(&format!("{s}{v}"), 20.0));
            }
        }
        for v in ["s2a", "s2b"] {
            preds.push(prediction(v, 12.0));
        }
        let sent = vec![
            conflict("s0a", "s0b", 8.5, "caution"),
            conflict("s0a", "s0b", 9.0, "warning"),
            conflict("s0a", "s0b", 11.0, NONE),
            conflict("s1a", "s1b", 3.0, "caution"),
            conflict("s1a", "s1b", 4.0, NONE),
            conflict("s3a", "s3b", 5.0, "caution"),
        ];
        let t = vec![
            truth("s0a", "s0b", 10.0, 10.5),
            truth("s1a", "s1b", 10.0, 10.5),
            truth("s2a", "s2b", 10.0, 10.5),
        ];
        let scenario_of = |v: &str| v[..2].to_string();
        let cx = Context {
            truth: &t,
            scenario_of: &scenario_of,
            hours: ["s0", "s1", "s2", "s3"]
                .iter()
                .map(|s| (s.to_string(), 0.01))
                .collect(),
        };
        let e = evaluate(&ConflictConfig::default(), &preds, &sent, &cx, false);
        let s = &e.live[0];
        assert_eq!(
            (
                s.reachable,
                s.caught,
                s.unreachable,
                s.alerts,
                s.false_alerts
            ),
            (2, 1, 1, 3, 2)
        );
        assert_eq!(s.recall, 0.5);
        assert_eq!(s.lead_median, Some(1.5));
        assert!((s.false_per_hour - 2.0 / 0.04).abs() < 1e-9);
        // False seconds: s1's [3, 4] (its conflict's horizon starts at 7) and s3's [5, 20];
        // s0's [8.5, 11] lies inside [10 − 3, 10.5] but for its last 0.5 s.
        let want = (1.0 + 15.0 + 0.5) / 0.04;
        assert!(
            (s.false_seconds_per_hour - want).abs() < 1e-6,
            "{}",
            s.false_seconds_per_hour
        );
        assert_eq!(s.missed, vec!["s1a/s1b@10.00".to_string()]);
        // Recall over two scenarios with one case each: 1 and 0, clustered SE 0.5.
        assert!((s.recall_se - 0.5).abs() < 1e-12, "{}", s.recall_se);
        // s3's alert is still open at the end: it runs to the pair's last prediction.
        let sp = spans(&preds);
        let refs: Vec<&Conflict> = sent.iter().collect();
        let eps = episodes(&refs, &sp["gan"]);
        assert_eq!(
            eps[&("s3a".to_string(), "s3b".to_string())],
            vec![(5.0, 20.0)]
        );
    }
}
