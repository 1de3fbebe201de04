//! Stage `conflict`: turns pairs of vehicles' latest predictions into the answer an operator
//! needs: will these two lose separation, how likely, and when?
//!
//! Inputs are `prediction/<model>` topics (a prediction carries its window's `t_last_ns`, and
//! cv's points are the state projection itself, so windows are not needed). Each vehicle's latest
//! prediction per model is kept. A new one is judged with every vehicle near it (a grid of
//! `cull_distance` cells: its own and the eight around it) whose latest prediction of the same
//! model is at most `max_lag` older, on the newer prediction's step times `t_last_ns + (k+1)·dt`;
//! the older one's points (and each of its samples) are interpolated linearly to those times,
//! extrapolated along their first or last segment.
//!
//! - `cv` is the DAIDALUS baseline: both states projected linearly from the prediction's first
//!   point and velocity, the first violation of the well-clear volume
//!   ([`crate::core::wellclear`]) within `lookahead`, found to `search_step`; probability 0 or 1.
//! - A model with samples (the GAN, GMR with `samples > 0`): per step, the share of the K×K sample
//!   pairs that violate the volume (each sample's velocity its own finite difference); the
//!   probability is the share of pairs that violate at any step, with the two-sample
//!   U-statistic's standard error; the first violation is the first step reaching `p_alert`.
//!   A model without samples is judged on its mean (probability 0 or 1).
//!
//! Levels (most severe first, configurable) are reached when the probability of a violation
//! within `within` seconds is at least `probability`. A pair's message goes out when its level
//! changes, at most every `every` seconds (vehicle time) while a conflict lasts, and once at
//! `none` when it ends, on `conflict/<a>/<b>` with `a < b`.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::Arc;

use serde::Deserialize;
use tracing::info;

use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io};
use crate::core::msg::{Conflict, HORIZON, Point, Prediction, now_ns, validate_id};
use crate::core::wellclear::WellClear;

/// One alert level: reached when a violation within `within` s has at least `probability`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Level {
    pub name: String,
    pub probability: f64,
    pub within: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConflictConfig {
    /// Horizontal distance threshold (DAIDALUS DTHR), m.
    #[serde(default = "default_dthr")]
    pub dthr: f64,
    /// Modified-tau threshold (TTHR), s.
    #[serde(default = "default_tthr")]
    pub tthr: f64,
    /// Vertical distance threshold (ZTHR), m.
    #[serde(default = "default_zthr")]
    pub zthr: f64,
    /// Time-to-co-altitude threshold (TCOA), s.
    #[serde(default)]
    pub tcoa: f64,
    /// How far ahead `cv`'s state projection looks, s.
    #[serde(default = "default_lookahead")]
    pub lookahead: f64,
    /// The projection's time step when searching for its first violation, s.
    #[serde(default = "default_search_step")]
    pub search_step: f64,
    /// A sampled model's first violation: the first step whose probability reaches this.
    #[serde(default = "default_p_alert")]
    pub p_alert: f64,
    /// Alert levels, most severe first.
    #[serde(default = "default_levels")]
    pub levels: Vec<Level>,
    /// While a conflict lasts, its message again after this many seconds of vehicle time.
    #[serde(default = "default_every")]
    pub every: f64,
    /// Two vehicles' latest predictions are judged together only this close in vehicle time, s.
    #[serde(default = "default_max_lag")]
    pub max_lag: f64,
    /// Grid cell of the spatial index, m: vehicles further apart than this (horizontally) in
    /// neighbouring cells or beyond are never judged together; at least dthr plus what two
    /// vehicles close in the lookahead.
    #[serde(default = "default_cull_distance")]
    pub cull_distance: f64,
    /// A vehicle whose newest prediction is this many seconds (vehicle time) behind its
    /// model's newest is forgotten: its pairs end (a conflict with a last message at `none`)
    /// and it is no longer judged, so memory and cost stay with the live fleet.
    #[serde(default = "default_forget_after")]
    pub forget_after: f64,
}

fn default_dthr() -> f64 {
    2.0
}
fn default_tthr() -> f64 {
    1.0
}
fn default_zthr() -> f64 {
    1.0
}
fn default_lookahead() -> f64 {
    1.0
}
fn default_search_step() -> f64 {
    0.01
}
fn default_p_alert() -> f64 {
    0.5
}
fn default_levels() -> Vec<Level> {
    vec![
        Level {
            name: "warning".into(),
            probability: 0.5,
            within: 0.5,
        },
        Level {
            name: "caution".into(),
            probability: 0.2,
            within: 1.0,
        },
    ]
}
fn default_every() -> f64 {
    1.0
}
fn default_max_lag() -> f64 {
    0.5
}
fn default_forget_after() -> f64 {
    5.0
}
fn default_cull_distance() -> f64 {
    20.0
}

impl Default for ConflictConfig {
    fn default() -> Self {
        Self {
            dthr: default_dthr(),
            tthr: default_tthr(),
            zthr: default_zthr(),
            tcoa: 0.0,
            lookahead: default_lookahead(),
            search_step: default_search_step(),
            p_alert: default_p_alert(),
            levels: default_levels(),
            every: default_every(),
            max_lag: default_max_lag(),
            cull_distance: default_cull_distance(),
            forget_after: default_forget_after(),
        }
    }
}

impl ConflictConfig {
    /// The well-clear volume these thresholds make.
    pub fn volume(&self) -> WellClear {
        WellClear {
            dthr: self.dthr,
            tthr: self.tthr,
            zthr: self.zthr,
            tcoa: self.tcoa,
        }
    }
}

impl Spec for ConflictConfig {
    fn problems(&self) -> Vec<String> {
        let mut out = self.volume().problems();
        let positive = [
            ("lookahead", self.lookahead),
            ("search_step", self.search_step),
            ("every", self.every),
            ("max_lag", self.max_lag),
            ("cull_distance", self.cull_distance),
            ("forget_after", self.forget_after),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                out.push(format!("{name} = {v} must be a finite number > 0"));
            }
        }
        if !(self.p_alert > 0.0 && self.p_alert <= 1.0) {
            out.push(format!("p_alert = {} must be in (0, 1]", self.p_alert));
        }
        if self.cull_distance < self.dthr {
            out.push(format!(
                "cull_distance = {} must be at least dthr = {}",
                self.cull_distance, self.dthr
            ));
        }
        let mut names = BTreeSet::new();
        for l in &self.levels {
            if let Err(e) = validate_id("level", &l.name) {
                out.push(format!("levels: {e}"));
            }
            if l.name == NONE || !names.insert(l.name.as_str()) {
                out.push(format!("levels: {:?} named twice, or `none`", l.name));
            }
            if !(l.probability > 0.0 && l.probability <= 1.0) {
                out.push(format!(
                    "levels: {} probability = {} must be in (0, 1]",
                    l.name, l.probability
                ));
            }
            if !(l.within.is_finite() && l.within > 0.0) {
                out.push(format!(
                    "levels: {} within = {} must be > 0",
                    l.name, l.within
                ));
            }
        }
        out
    }

    fn accepts(&self, t: &Topic) -> bool {
        matches!(t, Topic::Prediction { .. })
    }

    fn emits(&self, t: &Topic) -> bool {
        *t == Topic::Conflict
    }

    fn joins(&self) -> bool {
        true
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for ConflictConfig {
    const TYPE: &'static str = "conflict";
    const ROLE: Role = Role::Stage;
}

impl ConflictConfig {
    pub fn build(&self, cx: &BuildCx) -> Result<ConflictStage, BuildError> {
        if let Some(p) = self.problems().into_iter().next() {
            return Err(BuildError::Config {
                key: "conflict",
                why: p,
            });
        }
        Ok(ConflictStage::new(self.clone(), cx.site))
    }
}

const NONE: &str = "none";

/// A vehicle's latest prediction of one model, with its samples (the mean alone when it has
/// none), shared by the pairs that judge it.
struct Latest {
    t_last_ns: i64,
    dt: f64,
    clouds: Vec<[Point; HORIZON]>,
    cell: (i64, i64),
}

#[derive(Default)]
struct ModelState {
    latest: HashMap<String, Arc<Latest>>,
    grid: HashMap<(i64, i64), BTreeSet<String>>,
    /// Vehicle time of the last sweep for vehicles to forget, ns.
    swept_ns: Option<i64>,
}

struct PairState {
    level: String,
    sent_t_ns: i64,
}

/// Pairs looked at, culled by the grid, too far apart in time, and judged.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Counts {
    pub looked_at: u64,
    pub culled: u64,
    pub stale: u64,
    pub judged: u64,
}

pub struct ConflictStage {
    cfg: ConflictConfig,
    volume: WellClear,
    site: String,
    models: BTreeMap<String, ModelState>,
    pairs: HashMap<(String, String, String), PairState>,
    counts: Counts,
}

/// A prediction the stage refused: its vehicle (when known), the reason, and what it was.
#[derive(Debug, Clone, PartialEq)]
pub struct Refused {
    pub vehicle: Option<String>,
    pub reason: &'static str,
    pub detail: String,
}

/// What one prediction gave: the messages to send and what was refused.
#[derive(Debug, Default)]
pub struct Update {
    pub conflicts: Vec<Conflict>,
    pub refused: Vec<Refused>,
}

/// One pair's judgement.
#[derive(Debug, Clone, PartialEq)]
pub struct Judged {
    pub per_step: [f64; HORIZON],
    /// Per step, the share of pairs whose first violation is at or before it.
    pub cumulative: [f64; HORIZON],
    pub probability: f64,
    pub se: f64,
    /// Seconds after the common time of the first violation.
    pub first: Option<f64>,
}

/// Points of `cloud` (at `from + (k+1)·dt`) at `to + (k+1)·dt`, linearly, past the ends along
/// the first or last segment.
fn shifted(cloud: &[Point; HORIZON], from_ns: i64, to_ns: i64, dt: f64) -> [Point; HORIZON] {
    let off = (to_ns - from_ns) as f64 * 1e-9 / dt;
    std::array::from_fn(|k| {
        let x = k as f64 + off;
        let i = (x.floor() as i64).clamp(0, HORIZON as i64 - 2) as usize;
        let f = x - i as f64;
        std::array::from_fn(|a| cloud[i][a] + f * (cloud[i + 1][a] - cloud[i][a]))
    })
}

/// Each step's velocity: the finite difference into it (out of it at the first step).
fn velocities(cloud: &[Point; HORIZON], dt: f64) -> [Point; HORIZON] {
    std::array::from_fn(|k| {
        let (a, b) = if k == 0 { (0, 1) } else { (k - 1, k) };
        std::array::from_fn(|i| (cloud[b][i] - cloud[a][i]) / dt)
    })
}

fn sub(a: Point, b: Point) -> Point {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Per step, a cloud's bounding box (`[min, max]` per axis) and its samples' largest
/// horizontal and vertical speeds.
struct Bounds {
    lo: [Point; HORIZON],
    hi: [Point; HORIZON],
    speed_xy: [f64; HORIZON],
    speed_z: [f64; HORIZON],
}

fn bounds(clouds: &[[Point; HORIZON]], vel: &[[Point; HORIZON]]) -> Bounds {
    let mut b = Bounds {
        lo: [[f64::INFINITY; 3]; HORIZON],
        hi: [[f64::NEG_INFINITY; 3]; HORIZON],
        speed_xy: [0.0; HORIZON],
        speed_z: [0.0; HORIZON],
    };
    for (c, v) in clouds.iter().zip(vel) {
        for k in 0..HORIZON {
            for (i, x) in c[k].iter().enumerate() {
                b.lo[k][i] = b.lo[k][i].min(*x);
                b.hi[k][i] = b.hi[k][i].max(*x);
            }
            b.speed_xy[k] = b.speed_xy[k].max(v[k][0].hypot(v[k][1]));
            b.speed_z[k] = b.speed_z[k].max(v[k][2].abs());
        }
    }
    b
}

/// Whether no sample pair of two clouds can violate the volume at any step. A violation needs
/// a horizontal distance r ≤ DTHR + TTHR·|v_xy| (|s| ≤ DTHR, or a modified tau
/// (r² − DTHR²)/(−s·v) ≤ TTHR with −s·v ≤ r·|v|) and a vertical one ≤ ZTHR + TCOA·|v_z|, where
/// the relative speeds are at most the sum of the two clouds' fastest samples; the boxes'
/// gaps bound every pair's distances from below.
fn cannot_violate(volume: &WellClear, a: &Bounds, b: &Bounds) -> bool {
    (0..HORIZON).all(|k| {
        let gap = |i: usize| {
            (a.lo[k][i] - b.hi[k][i])
                .max(b.lo[k][i] - a.hi[k][i])
                .max(0.0)
        };
        let r = gap(0).hypot(gap(1));
        let reach_xy = volume.dthr + volume.tthr * (a.speed_xy[k] + b.speed_xy[k]);
        let reach_z = volume.zthr + volume.tcoa * (a.speed_z[k] + b.speed_z[k]);
        // A hair of slack: rounding must never skip a pair on the boundary.
        let beyond = |d: f64, reach: f64| d > reach * (1.0 + 1e-9) + 1e-12;
        beyond(r, reach_xy) || beyond(gap(2), reach_z)
    })
}

/// The sampled judgement of two vehicles' clouds on common step times `dt` apart. Pairs of
/// clouds too far apart for any sample pair to violate skip the K×K loop (the same result:
/// every figure 0).
pub fn judge_samples(
    volume: &WellClear,
    a: &[[Point; HORIZON]],
    b: &[[Point; HORIZON]],
    dt: f64,
) -> Judged {
    let va: Vec<_> = a.iter().map(|c| velocities(c, dt)).collect();
    let vb: Vec<_> = b.iter().map(|c| velocities(c, dt)).collect();
    if !a.is_empty() && !b.is_empty() && cannot_violate(volume, &bounds(a, &va), &bounds(b, &vb)) {
        return Judged {
            per_step: [0.0; HORIZON],
            cumulative: [0.0; HORIZON],
            probability: 0.0,
            se: 0.0,
            first: None,
        };
    }
    judge_pairs(volume, a, b, &va, &vb)
}

/// Every sample pair judged at every step.
fn judge_pairs(
    volume: &WellClear,
    a: &[[Point; HORIZON]],
    b: &[[Point; HORIZON]],
    va: &[[Point; HORIZON]],
    vb: &[[Point; HORIZON]],
) -> Judged {
    let mut per_step = [0.0; HORIZON];
    let mut first_at = [0.0; HORIZON];
    let mut row = vec![0.0; a.len()];
    let mut col = vec![0.0; b.len()];
    for (i, ca) in a.iter().enumerate() {
        for (j, cb) in b.iter().enumerate() {
            let mut any = false;
            for k in 0..HORIZON {
                if volume.violated(sub(ca[k], cb[k]), sub(va[i][k], vb[j][k])) {
                    per_step[k] += 1.0;
                    if !any {
                        first_at[k] += 1.0;
                        any = true;
                    }
                }
            }
            if any {
                row[i] += 1.0;
                col[j] += 1.0;
            }
        }
    }
    let pairs = (a.len() * b.len()).max(1) as f64;
    per_step.iter_mut().for_each(|p| *p /= pairs);
    let mut cumulative = [0.0; HORIZON];
    let mut acc = 0.0;
    for k in 0..HORIZON {
        acc += first_at[k] / pairs;
        cumulative[k] = acc;
    }
    let probability = cumulative[HORIZON - 1];
    row.iter_mut().for_each(|r| *r /= b.len().max(1) as f64);
    col.iter_mut().for_each(|c| *c /= a.len().max(1) as f64);
    let var = |v: &[f64]| {
        if v.len() < 2 {
            return 0.0;
        }
        let m = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64
    };
    let se = (var(&row) / a.len() as f64 + var(&col) / b.len() as f64).sqrt();
    Judged {
        per_step,
        cumulative,
        probability,
        se,
        first: None,
    }
}

/// The DAIDALUS judgement of two cv predictions: the states at the common time (a point one
/// step before the first predicted one), projected linearly.
pub fn judge_projection(
    volume: &WellClear,
    a: &[Point; HORIZON],
    b: &[Point; HORIZON],
    dt: f64,
    lookahead: f64,
    search_step: f64,
) -> Judged {
    let (va, vb) = (velocities(a, dt)[0], velocities(b, dt)[0]);
    let now = |p: Point, v: Point| -> Point { std::array::from_fn(|i| p[i] - v[i] * dt) };
    let s = sub(now(a[0], va), now(b[0], vb));
    let v = sub(va, vb);
    let first = volume.first_violation(s, v, lookahead, search_step);
    let per_step = std::array::from_fn(|k| {
        let t = (k + 1) as f64 * dt;
        let at = std::array::from_fn(|i| s[i] + t * v[i]);
        if volume.violated(at, v) { 1.0 } else { 0.0 }
    });
    let cumulative = std::array::from_fn(|k| {
        let t = (k + 1) as f64 * dt;
        if first.is_some_and(|f| f <= t + 1e-12) {
            1.0
        } else {
            0.0
        }
    });
    Judged {
        per_step,
        cumulative,
        probability: if first.is_some() { 1.0 } else { 0.0 },
        se: 0.0,
        first,
    }
}

impl ConflictStage {
    /// A stage for `site` with a checked `cfg` (see [`Spec::problems`]); driven by [`Self::update`]
    /// without a bus by the conflict evaluation and its benchmark.
    pub fn new(cfg: ConflictConfig, site: &str) -> Self {
        Self {
            volume: cfg.volume(),
            cfg,
            site: site.to_string(),
            models: BTreeMap::new(),
            pairs: HashMap::new(),
            counts: Counts::default(),
        }
    }

    /// Pairs looked at, culled, stale and judged so far.
    pub fn counts(&self) -> Counts {
        self.counts
    }

    fn cell(&self, p: Point) -> (i64, i64) {
        let c = self.cfg.cull_distance;
        ((p[0] / c).floor() as i64, (p[1] / c).floor() as i64)
    }

    /// The level a judgement reaches: the first configured one whose probability within its
    /// time is met.
    fn level(&self, j: &Judged, dt: f64) -> String {
        for l in &self.cfg.levels {
            let within = match j.first {
                // cv: the projection's own first violation time.
                Some(t) => {
                    if t <= l.within {
                        1.0
                    } else {
                        0.0
                    }
                }
                None => {
                    let steps = ((l.within / dt) + 1e-9).floor() as usize;
                    if steps == 0 {
                        0.0
                    } else {
                        j.cumulative[steps.min(HORIZON) - 1]
                    }
                }
            };
            if within >= l.probability {
                return l.name.clone();
            }
        }
        NONE.to_string()
    }

    /// Forgets the vehicles of `model` whose newest prediction is more than `forget_after`
    /// behind `at_ns`, looking at most once a second of vehicle time; each of their pairs that
    /// was in conflict ends with a message at `none`.
    fn forget_stale(&mut self, model: &str, at_ns: i64, dt: f64) -> Vec<Conflict> {
        let Some(state) = self.models.get_mut(model) else {
            return Vec::new();
        };
        if state.swept_ns.is_some_and(|t| at_ns < t + 1_000_000_000) {
            return Vec::new();
        }
        state.swept_ns = Some(at_ns);
        let cutoff = at_ns - (self.cfg.forget_after * 1e9) as i64;
        let gone: BTreeSet<String> = state
            .latest
            .iter()
            .filter(|(_, l)| l.t_last_ns < cutoff)
            .map(|(v, _)| v.clone())
            .collect();
        if gone.is_empty() {
            return Vec::new();
        }
        for v in &gone {
            if let Some(l) = state.latest.remove(v)
                && let Some(set) = state.grid.get_mut(&l.cell)
            {
                set.remove(v);
            }
        }
        state.grid.retain(|_, set| !set.is_empty());
        let mut ended = Vec::new();
        self.pairs.retain(|(m, a, b), st| {
            if m != model || !(gone.contains(a) || gone.contains(b)) {
                return true;
            }
            if st.level != NONE {
                ended.push(Conflict {
                    site: self.site.clone(),
                    vehicle_a: a.clone(),
                    vehicle_b: b.clone(),
                    model: m.clone(),
                    t_ns: at_ns,
                    dt,
                    probability: 0.0,
                    probability_se: 0.0,
                    per_step: None,
                    t_violation_ns: None,
                    level: NONE.to_string(),
                    assessed_ns: now_ns(),
                });
            }
            false
        });
        ended.sort_by(|x, y| (&x.vehicle_a, &x.vehicle_b).cmp(&(&y.vehicle_a, &y.vehicle_b)));
        ended
    }

    /// Stores a prediction and judges its vehicle with every near one.
    pub fn update(&mut self, mut p: Prediction) -> Update {
        let mut up = Update::default();
        if p.site != self.site {
            up.refused.push(Refused {
                vehicle: None,
                reason: "other_site",
                detail: format!("prediction of {} from site {:?}", p.vehicle, p.site),
            });
            return up;
        }
        // The samples are moved, not copied: K × 30 numbers a prediction.
        let clouds = match p.samples.take() {
            Some(s) if !s.is_empty() => s,
            _ => vec![p.points],
        };
        let finite = p.dt.is_finite()
            && p.dt > 0.0
            && clouds
                .iter()
                .chain(std::iter::once(&p.points))
                .flatten()
                .flatten()
                .all(|v| v.is_finite());
        if !finite {
            up.refused.push(Refused {
                vehicle: Some(p.vehicle.clone()),
                reason: "non_finite",
                detail: format!(
                    "prediction {} of {} by {}",
                    p.window_seq, p.vehicle, p.model
                ),
            });
            return up;
        }
        up.conflicts
            .extend(self.forget_stale(&p.model, p.t_last_ns, p.dt));
        let cell = self.cell(p.points[0]);
        let max_lag = self.cfg.max_lag;
        let model = self.models.entry(p.model.clone()).or_default();
        if let Some(old) = model.latest.get(&p.vehicle) {
            if p.t_last_ns <= old.t_last_ns {
                let reason = if p.t_last_ns == old.t_last_ns {
                    "duplicate"
                } else {
                    "out_of_order"
                };
                up.refused.push(Refused {
                    vehicle: Some(p.vehicle.clone()),
                    reason,
                    detail: format!(
                        "prediction {} at {} ns after one at {} ns",
                        p.window_seq, p.t_last_ns, old.t_last_ns
                    ),
                });
                return up;
            }
            let old_cell = old.cell;
            if let Some(set) = model.grid.get_mut(&old_cell) {
                set.remove(&p.vehicle);
            }
        }
        let me = Arc::new(Latest {
            t_last_ns: p.t_last_ns,
            dt: p.dt,
            clouds,
            cell,
        });
        model.latest.insert(p.vehicle.clone(), me.clone());
        model
            .grid
            .entry(cell)
            .or_default()
            .insert(p.vehicle.clone());
        let mut near = Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                if let Some(set) = model.grid.get(&(cell.0 + dx, cell.1 + dy)) {
                    near.extend(set.iter().filter(|v| **v != p.vehicle).cloned());
                }
            }
        }
        let others = model.latest.len() as u64 - 1;
        self.counts.looked_at += others;
        self.counts.culled += others - near.len() as u64;
        let mut dt_mismatch = false;
        let mut judged = Vec::new();
        for other in near {
            let Some(them) = model.latest.get(&other).cloned() else {
                continue;
            };
            let lag = (me.t_last_ns - them.t_last_ns) as f64 * 1e-9;
            if lag > max_lag {
                self.counts.stale += 1;
                continue;
            }
            if (them.dt - me.dt).abs() > 1e-9 {
                dt_mismatch = true;
                continue;
            }
            judged.push((other, them));
        }
        if dt_mismatch {
            up.refused.push(Refused {
                vehicle: Some(p.vehicle.clone()),
                reason: "dt_mismatch",
                detail: format!(
                    "prediction {} of {} at dt = {} s beside others at another dt",
                    p.window_seq, p.vehicle, p.dt
                ),
            });
        }
        let out = &mut up.conflicts;
        for (other, them) in judged {
            self.counts.judged += 1;
            let theirs: Vec<[Point; HORIZON]> = them
                .clouds
                .iter()
                .map(|c| shifted(c, them.t_last_ns, me.t_last_ns, me.dt))
                .collect();
            let j = if p.model == "cv" {
                judge_projection(
                    &self.volume,
                    &me.clouds[0],
                    &theirs[0],
                    me.dt,
                    self.cfg.lookahead,
                    self.cfg.search_step,
                )
            } else {
                judge_samples(&self.volume, &me.clouds, &theirs, me.dt)
            };
            let level = self.level(&j, me.dt);
            let t_violation_ns = match j.first {
                Some(t) => Some(me.t_last_ns + (t * 1e9).round() as i64),
                None => j
                    .per_step
                    .iter()
                    .position(|q| *q >= self.cfg.p_alert)
                    .map(|k| me.t_last_ns + (((k + 1) as f64 * me.dt) * 1e9).round() as i64),
            };
            let (a, b) = if p.vehicle < other {
                (p.vehicle.clone(), other)
            } else {
                (other, p.vehicle.clone())
            };
            let key = (p.model.clone(), a.clone(), b.clone());
            let every_ns = (self.cfg.every * 1e9) as i64;
            let send = match self.pairs.get(&key) {
                None => level != NONE,
                Some(s) if s.level != level => true,
                Some(s) => level != NONE && me.t_last_ns - s.sent_t_ns >= every_ns,
            };
            if !send {
                continue;
            }
            self.pairs.insert(
                key,
                PairState {
                    level: level.clone(),
                    sent_t_ns: me.t_last_ns,
                },
            );
            out.push(Conflict {
                site: self.site.clone(),
                vehicle_a: a,
                vehicle_b: b,
                model: p.model.clone(),
                t_ns: me.t_last_ns,
                dt: me.dt,
                probability: j.probability,
                probability_se: j.se,
                per_step: Some(j.per_step),
                t_violation_ns,
                level,
                assessed_ns: now_ns(),
            });
        }
        up
    }
}

impl Component for ConflictStage {
    fn run(mut self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        while let Some(m) = io.recv() {
            let Some(p) = io.decode::<Prediction>(m.payload) else {
                continue;
            };
            let up = self.update(p);
            for r in up.refused {
                match &r.vehicle {
                    Some(v) => io.drop_vehicle(v, r.reason, r.detail),
                    None => io.drop_msg(r.reason, r.detail),
                }
            }
            for c in up.conflicts {
                io.publish(&format!("{}/{}", c.vehicle_a, c.vehicle_b), &c)?;
            }
        }
        let c = self.counts;
        info!(
            looked_at = c.looked_at,
            culled = c.culled,
            stale = c.stale,
            judged = c.judged,
            "conflict stage done (pairs)"
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use proptest::prelude::*;

    use super::*;
    use crate::component::UpstreamDt;
    use crate::component::harness::{Driven, cx, drive};
    use crate::core::msg::AnyMessage;

    const DT: f64 = 0.1;

    /// A prediction of `vehicle` at window `seq` (t_last = seq·dt): from `start` at velocity `v`.
    fn linear(model: &str, vehicle: &str, seq: u64, start: Point, v: Point) -> Prediction {
        let t0 = seq as f64 * DT;
        Prediction {
            site: "t".into(),
            vehicle: vehicle.into(),
            frame: "site-enu".into(),
            model: model.into(),
            model_version: "test".into(),
            window_seq: seq,
            t_last_ns: (t0 * 1e9).round() as i64,
            dt: DT,
            points: std::array::from_fn(|k| {
                let t = t0 + (k + 1) as f64 * DT;
                std::array::from_fn(|i| start[i] + v[i] * t)
            }),
            samples: None,
            cov: None,
            window_created_ns: 0,
            predicted_ns: 0,
        }
    }

    fn run(cfg: &ConflictConfig, models: &[&str], msgs: Vec<Prediction>) -> Driven {
        let inputs: Vec<Topic> = models
            .iter()
            .map(|m| Topic::Prediction {
                model: m.to_string(),
            })
            .collect();
        let cx = cx(
            Path::new("."),
            "conflict",
            &inputs,
            Some(&Topic::Conflict),
            UpstreamDt::None,
        );
        let stage = cfg.build(&cx).expect("build");
        let fed: Vec<(Topic, Vec<(String, AnyMessage)>)> = inputs
            .iter()
            .map(|t| {
                let Topic::Prediction { model } = t else {
                    unreachable!()
                };
                let of: Vec<_> = msgs
                    .iter()
                    .filter(|p| &p.model == model)
                    .map(|p| (p.vehicle.clone(), AnyMessage::Prediction(p.clone())))
                    .collect();
                (t.clone(), of)
            })
            .collect();
        let d = drive(Box::new(stage), "t", &fed, Some(&Topic::Conflict), 64).unwrap();
        d.assert_ran();
        d
    }

    /// Head-on at 8 m/s closing from 12 m (default volume: DTHR 2 m, TTHR 1 s, ZTHR 1 m): the
    /// projection violates when tau (4 − r²)/(−8 r) reaches 1 s, r = 4 + √20 = 8.47 m, 0.44 s
    /// after the first window: a warning from the start, then every second, and `none` once
    /// they have passed and diverge.
    #[test]
    fn a_head_on_pair_is_a_daidalus_warning_that_ends() {
        let mut msgs = Vec::new();
        for seq in 0..40 {
            msgs.push(linear("cv", "a", seq, [0.0, 0.0, 5.0], [4.0, 0.0, 0.0]));
            msgs.push(linear("cv", "b", seq, [12.0, 0.0, 5.0], [-4.0, 0.0, 0.0]));
        }
        let d = run(&ConflictConfig::default(), &["cv"], msgs);
        let got: Vec<Conflict> = d.messages();
        assert!(!got.is_empty());
        let first = &got[0];
        assert_eq!(
            (first.vehicle_a.as_str(), first.vehicle_b.as_str()),
            ("a", "b")
        );
        assert_eq!(first.level, "warning", "{first:?}");
        assert_eq!(first.probability, 1.0);
        // b's first window (seq 0) is judged with a's: states at t = 0, 12 m apart.
        let tv = first.t_violation_ns.expect("a violation time") as f64 * 1e-9;
        let want = (12.0 - (4.0 + 20f64.sqrt())) / 8.0;
        assert!((tv - want).abs() <= 0.011, "{tv} vs {want}");
        assert_eq!(got.last().unwrap().level, NONE, "{:?}", got.last());
        assert!(got.iter().all(|c| c.model == "cv"));
        // Level changes and the every-second repeat only: far fewer messages than windows.
        assert!(got.len() < 10, "{}", got.len());
    }

    /// Two vehicles hovering 1 m apart are in conflict; then b stops sending (it landed, or
    /// its track ended) while a goes on: 5 s of vehicle time later b is forgotten, the pair's
    /// conflict ends with a message at `none`, and b is no longer looked at.
    #[test]
    fn a_vehicle_that_stops_is_forgotten_and_its_conflict_ends() {
        let mut stage = ConflictStage::new(ConflictConfig::default(), "t");
        let mut sent = Vec::new();
        let feed =
            |stage: &mut ConflictStage, sent: &mut Vec<Conflict>, v: &str, seq: u64, x: f64| {
                let up = stage.update(linear("cv", v, seq, [x, 0.0, 5.0], [0.0; 3]));
                assert!(up.refused.is_empty(), "{:?}", up.refused);
                sent.extend(up.conflicts);
            };
        for seq in 0..10 {
            feed(&mut stage, &mut sent, "a", seq, 0.0);
            feed(&mut stage, &mut sent, "b", seq, 1.0);
        }
        assert_eq!(sent.last().map(|c| c.level.as_str()), Some("warning"));
        let looked_before = stage.counts().looked_at;
        // a alone from 1 s to 8 s: b's last window was at 0.9 s.
        for seq in 10..80 {
            feed(&mut stage, &mut sent, "a", seq, 0.0);
        }
        let end = sent.last().unwrap();
        assert_eq!(
            (end.level.as_str(), end.vehicle_b.as_str(), end.probability),
            (NONE, "b", 0.0)
        );
        assert!(end.per_step.is_none());
        let t_end = end.t_ns as f64 * 1e-9;
        assert!((5.9..7.0).contains(&t_end), "ended at {t_end} s");
        assert_eq!(sent.iter().filter(|c| c.level == NONE).count(), 1);
        // After it was forgotten a is alone: nothing more is looked at.
        let looked = stage.counts().looked_at - looked_before;
        assert!(
            looked < 70,
            "{looked} pairs looked at for 70 windows of a alone"
        );
    }

    #[test]
    fn diverging_and_distant_pairs_raise_nothing_and_distant_ones_are_culled() {
        let mut msgs = Vec::new();
        for seq in 0..20 {
            msgs.push(linear("cv", "a", seq, [0.0, 0.0, 5.0], [-4.0, 0.0, 0.0]));
            msgs.push(linear("cv", "b", seq, [5.0, 0.0, 5.0], [4.0, 0.0, 0.0]));
            msgs.push(linear(
                "cv",
                "far",
                seq,
                [500.0, 500.0, 5.0],
                [0.0, 0.0, 0.0],
            ));
        }
        let d = run(&ConflictConfig::default(), &["cv"], msgs);
        assert!(d.messages::<Conflict>().is_empty());
    }

    #[test]
    fn the_grid_culls_pairs_that_are_far_apart() {
        // The counts are the stage's own: no bus is needed to drive it.
        let mut stage = ConflictStage::new(ConflictConfig::default(), "t");
        for seq in 0..5 {
            for (v, x) in [("a", 0.0), ("b", 3.0), ("far", 900.0)] {
                let up = stage.update(linear("cv", v, seq, [x, 0.0, 5.0], [0.0; 3]));
                assert!(up.refused.is_empty(), "{:?}", up.refused);
            }
        }
        let c = stage.counts;
        assert!(c.culled > 0 && c.judged > 0, "{c:?}");
        // Only a-b is ever judged: far is culled against both, every time.
        assert_eq!(c.looked_at, c.culled + c.judged + c.stale, "{c:?}");
    }

    /// Samples: a cloud is judged pair by pair.
    #[test]
    fn sampled_probability_counts_sample_pairs() {
        let vol = ConflictConfig::default().volume();
        let near = |x: f64| -> [Point; HORIZON] { [[x, 0.0, 5.0]; HORIZON] };
        // a: two samples at 0; b: one at 1 m (inside), one at 30 m (outside).
        let j = judge_samples(&vol, &[near(0.0), near(0.0)], &[near(1.0), near(30.0)], DT);
        assert_eq!(j.probability, 0.5);
        assert_eq!(j.per_step, [0.5; HORIZON]);
        assert_eq!(j.cumulative[0], 0.5);
        // Each a-sample's row mean is 0.5 (no spread); b's column means are 1 and 0.
        let want_se = (0.0 / 2.0 + 0.5 / 2.0f64).sqrt();
        assert!((j.se - want_se).abs() < 1e-12, "{} vs {want_se}", j.se);
    }

    proptest! {
        /// The bounds skip only pairs of clouds that cannot violate: with or without them, the
        /// judgement is the same, for clouds placed anywhere from overlapping to far apart.
        #[test]
        fn the_bounds_skip_only_pairs_that_cannot_violate(
            a in proptest::collection::vec(
                (-3.0f64..3.0, -3.0f64..3.0, 0.0f64..2.0, -4.0f64..4.0, -4.0f64..4.0, -1.0f64..1.0), 1..5),
            b in proptest::collection::vec(
                (-3.0f64..3.0, -3.0f64..3.0, 0.0f64..2.0, -4.0f64..4.0, -4.0f64..4.0, -1.0f64..1.0), 1..5),
            off in (-15.0f64..15.0, -15.0f64..15.0, -4.0f64..4.0),
            tcoa in 0.0f64..2.0,
        ) {
            let vol = WellClear { tcoa, ..ConflictConfig::default().volume() };
            let cloud = |s: &(f64, f64, f64, f64, f64, f64), o: (f64, f64, f64)| -> [Point; HORIZON] {
                std::array::from_fn(|k| {
                    let t = (k + 1) as f64 * DT;
                    [s.0 + o.0 + s.3 * t, s.1 + o.1 + s.4 * t, s.2 + o.2 + s.5 * t]
                })
            };
            let ca: Vec<_> = a.iter().map(|s| cloud(s, (0.0, 0.0, 0.0))).collect();
            let cb: Vec<_> = b.iter().map(|s| cloud(s, off)).collect();
            let va: Vec<_> = ca.iter().map(|c| velocities(c, DT)).collect();
            let vb: Vec<_> = cb.iter().map(|c| velocities(c, DT)).collect();
            let full = judge_pairs(&vol, &ca, &cb, &va, &vb);
            prop_assert_eq!(judge_samples(&vol, &ca, &cb, DT), full);
        }

        /// Identical sample sets inside the volume give 1; sets further apart than it give 0.
        #[test]
        fn identical_sets_inside_give_one_and_distant_sets_zero(
            xs in proptest::collection::vec((-50.0f64..50.0, -50.0f64..50.0, 0.0f64..30.0), 1..6),
            gap in 2.5f64..100.0,
        ) {
            let vol = ConflictConfig::default().volume();
            let clouds: Vec<[Point; HORIZON]> =
                xs.iter().map(|&(x, y, z)| [[x, y, z]; HORIZON]).collect();
            let same = judge_samples(&vol, &clouds, &clouds, DT);
            // Pairs of one sample with itself violate; different samples may or may not.
            prop_assert!(same.probability >= 1.0 / clouds.len() as f64 - 1e-12);
            let one = &clouds[..1];
            prop_assert_eq!(judge_samples(&vol, one, one, DT).probability, 1.0);
            // Every b-sample `gap` above every a-sample's highest point (hovering: no tau).
            let top = xs.iter().map(|p| p.2).fold(f64::MIN, f64::max);
            let above: Vec<[Point; HORIZON]> = xs
                .iter()
                .map(|&(x, y, _)| [[x, y, top + vol.zthr + gap]; HORIZON])
                .collect();
            prop_assert_eq!(judge_samples(&vol, &clouds, &above, DT).probability, 0.0);
        }
    }

    #[test]
    fn bad_input_is_counted_by_reason() {
        let mut msgs = vec![
            linear("cv", "a", 0, [0.0, 0.0, 5.0], [0.0; 3]),
            linear("cv", "a", 0, [0.0, 0.0, 5.0], [0.0; 3]),
        ];
        let mut other_dt = linear("cv", "b", 1, [1.0, 0.0, 5.0], [0.0; 3]);
        other_dt.dt = 0.2;
        msgs.push(other_dt);
        let mut nan = linear("cv", "c", 1, [1.0, 0.0, 5.0], [0.0; 3]);
        nan.points[4][1] = f64::NAN;
        msgs.push(nan);
        let mut elsewhere = linear("cv", "d", 1, [1.0, 0.0, 5.0], [0.0; 3]);
        elsewhere.site = "other".into();
        msgs.push(elsewhere);
        let mut nan_sample = linear("gan", "e", 1, [1.0, 0.0, 5.0], [0.0; 3]);
        nan_sample.samples = Some(vec![[[0.0, f64::INFINITY, 1.0]; HORIZON]]);
        msgs.push(nan_sample);
        let d = run(&ConflictConfig::default(), &["cv", "gan"], msgs);
        let dropped = &d.counters.dropped;
        for (reason, n) in [
            ("duplicate", 1),
            ("dt_mismatch", 1),
            ("non_finite", 2),
            ("other_site", 1),
        ] {
            assert_eq!(dropped.get(reason), Some(&n), "{reason}: {dropped:?}");
        }
        assert!(d.messages::<Conflict>().is_empty());
    }

    #[test]
    fn bad_config_is_refused_naming_the_key() {
        let cfg = ConflictConfig {
            dthr: -1.0,
            p_alert: 0.0,
            levels: vec![Level {
                name: "none".into(),
                probability: 2.0,
                within: 0.0,
            }],
            ..ConflictConfig::default()
        };
        let p = cfg.problems().join("\n");
        for want in [
            "dthr = -1",
            "p_alert = 0",
            "\"none\"",
            "probability = 2",
            "within = 0",
        ] {
            assert!(p.contains(want), "{want} not in {p}");
        }
        assert!(ConflictConfig::default().problems().is_empty());
    }
}
