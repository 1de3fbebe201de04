//! Message types carried between stages, defined once.
//!
//! On the bus every message is UTF-8 JSON, one object per zenoh sample, described by a
//! versioned JSON Schema under `schemas/wire/` (for example `prediction.v1.schema.json`).
//! The zenoh encoding of each sample is `application/json;<schema id>`, so a subscriber in any
//! language learns which schema decodes it. Times are integer nanoseconds: `t_ns` is the
//! vehicle's own clock, `*_ns` stamps named after an event are the host's wall clock (Unix epoch).

use arrow_array::{ArrayRef, RecordBatch};
use arrow_schema::Field;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::column::{Column, ColumnError, flat_list, list_field, read_parts};
use super::table::table;

/// What [`validate_id`] accepts, as the wire schemas' pattern for ids.
pub const ID_PATTERN: &str = "^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}$";

/// Number of observed points in a window, and of predicted points in a prediction.
pub const HORIZON: usize = 10;

/// A 3-D point, `[x, y, z]`, in the frame named by the message.
pub type Point = [f64; 3];

/// Errors from naming and decoding messages.
#[derive(Debug, Error, PartialEq)]
pub enum MsgError {
    /// An id (vehicle, site, model, component) that cannot be used as one zenoh key chunk.
    #[error("invalid {what} id {id:?}: {why}")]
    InvalidId {
        what: &'static str,
        id: String,
        why: String,
    },
    /// A payload that is not valid JSON of the expected type.
    #[error("malformed {schema} payload: {why}")]
    Malformed { schema: &'static str, why: String },
}

/// Checks that `id` is usable as a single key chunk: non-empty, at most 64 bytes of ASCII
/// letters, digits, `-`, `_` or `.`, so it can never contain zenoh's `/`, `*`, `$`, `?`, `#`, `@`.
pub fn validate_id(what: &'static str, id: &str) -> Result<(), MsgError> {
    let bad = |why: String| MsgError::InvalidId {
        what,
        id: id.to_string(),
        why,
    };
    if id.is_empty() {
        return Err(bad("empty".into()));
    }
    if id.len() > 64 {
        return Err(bad(format!("{} bytes, at most 64", id.len())));
    }
    if let Some(c) = id
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
    {
        return Err(bad(format!(
            "character {c:?} not allowed (use A-Z a-z 0-9 - _ .)"
        )));
    }
    if id.starts_with('.') {
        return Err(bad("must not start with '.'".into()));
    }
    Ok(())
}

/// A message type with a wire schema.
pub trait Message: Serialize + for<'de> Deserialize<'de> + JsonSchema {
    /// Schema id, also the file stem under `schemas/wire/`, e.g. `touchdown.position.v1`.
    const SCHEMA: &'static str;

    /// The wire JSON Schema (`schemas/wire/<SCHEMA>.schema.json`), derived from the type: its
    /// fields, their docs, constraints and which of them may be left out.
    fn wire_schema() -> serde_json::Value {
        let mut settings = schemars::generate::SchemaSettings::draft2020_12();
        // Self-contained properties: a reader sees each field's schema where it is named.
        settings.inline_subschemas = true;
        let schema = settings.into_generator().into_root_schema_for::<Self>();
        let mut v = schema.to_value();
        plain_docs(&mut v);
        if let Some(o) = v.as_object_mut() {
            let doc = o
                .get("description")
                .and_then(|d| d.as_str())
                .unwrap_or_default()
                .to_string();
            let encoding = format!("zenoh encoding application/json;{}", Self::SCHEMA);
            o.insert("$id".into(), Self::SCHEMA.into());
            o.insert(
                "description".into(),
                if doc.is_empty() {
                    encoding
                } else {
                    format!("{doc}\n\n{encoding}")
                }
                .into(),
            );
        }
        v
    }

    /// Encodes as the wire JSON.
    fn encode(&self) -> Vec<u8> {
        // Serialising these plain structs cannot fail (no maps with non-string keys).
        serde_json::to_vec(self).unwrap_or_default()
    }

    /// Decodes wire JSON, naming the schema in the error.
    fn decode(bytes: &[u8]) -> Result<Self, MsgError> {
        serde_json::from_slice(bytes).map_err(|e| MsgError::Malformed {
            schema: Self::SCHEMA,
            why: e.to_string(),
        })
    }
}

/// Rust doc links (``[`Window`]``) as plain code spans in a schema's descriptions.
fn plain_docs(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(o) => {
            for (k, x) in o.iter_mut() {
                match x {
                    serde_json::Value::String(d) if k == "description" => {
                        *d = d.replace("[`", "`").replace("`]", "`");
                    }
                    _ => plain_docs(x),
                }
            }
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(plain_docs),
        _ => {}
    }
}

table! {
    #[table(name = "position", version = 2, wall = recv_ns)]
    /// One position fix of one vehicle, as a source delivered it.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    pub struct Position {
        #[schemars(regex(pattern = ID_PATTERN))]
        pub site: String,
        #[schemars(regex(pattern = ID_PATTERN))]
        pub vehicle: String,
        /// Id of the source component that produced it.
        #[schemars(regex(pattern = ID_PATTERN))]
        pub source: String,
        /// Coordinate frame, e.g. `site-enu` (x east, y north, z up, metres, origin at the pad).
        pub frame: String,
        /// Vehicle (or log) time, ns.
        pub t_ns: i64,
        /// Host wall-clock time when the source received it, ns since the Unix epoch.
        pub recv_ns: i64,
        /// Per (source, vehicle) sequence number, from 0.
        pub seq: u64,
        /// The vehicle's track at this source, from 0. A new track starts after a reboot (vehicle
        /// time going backwards) or a touchdown: the window stage restarts the vehicle there.
        #[serde(default)]
        [added = 2]
        pub track: u32,
        /// The last fix of its track (the vehicle has landed): the window stage forgets the vehicle
        /// after it, so nothing is predicted for a landed aircraft.
        #[serde(default)]
        [added = 2]
        pub end_of_track: bool,
        pub x: f64,
        pub y: f64,
        pub z: f64,
    }
}

impl Message for Position {
    const SCHEMA: &'static str = "touchdown.position.v2";
}

impl Position {
    pub fn point(&self) -> Point {
        [self.x, self.y, self.z]
    }
}

table! {
    #[table(name = "window", version = 2, wall = created_ns)]
    /// The last [`HORIZON`] points of a vehicle's track, resampled at a fixed step.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    pub struct Window {
        #[schemars(regex(pattern = ID_PATTERN))]
        pub site: String,
        #[schemars(regex(pattern = ID_PATTERN))]
        pub vehicle: String,
        pub frame: String,
        /// Resampling step, seconds.
        #[schemars(extend("exclusiveMinimum" = 0))]
        pub dt: f64,
        /// Largest gap between samples the resampler bridged, seconds (a longer one reset the track).
        pub max_gap: f64,
        /// Per-vehicle window number, from 0, as emitted by the window stage (it goes on across tracks).
        pub seq: u64,
        /// The [`Position::track`] its points come from.
        #[serde(default)]
        [added = 2]
        pub track: u32,
        /// Vehicle time of the last point, ns (a multiple of dt).
        pub t_last_ns: i64,
        /// Host wall-clock time when the window was emitted, ns.
        pub created_ns: i64,
        /// Oldest first; `points[9]` is at `t_last_ns`, `points[i]` at `t_last_ns - (9 - i) * dt`.
        [column = ""]
        pub points: [Point; HORIZON],
    }
}

impl Message for Window {
    const SCHEMA: &'static str = "touchdown.window.v2";
}

table! {
    #[table(name = "prediction", version = 1, wall = predicted_ns)]
    /// A model's prediction of the next [`HORIZON`] points after a window.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    pub struct Prediction {
        #[schemars(regex(pattern = ID_PATTERN))]
        pub site: String,
        #[schemars(regex(pattern = ID_PATTERN))]
        pub vehicle: String,
        pub frame: String,
        /// Model name (the key chunk after `prediction/`), e.g. `cv`.
        #[schemars(regex(pattern = ID_PATTERN))]
        pub model: String,
        pub model_version: String,
        /// `seq` of the window it answers.
        pub window_seq: u64,
        /// `t_last_ns` of that window; `points[k]` is at `t_last_ns + (k + 1) * dt`.
        pub t_last_ns: i64,
        #[schemars(extend("exclusiveMinimum" = 0))]
        pub dt: f64,
        /// Point prediction (mean), nearest first.
        [column = ""]
        pub points: [Point; HORIZON],
        /// Optional samples of the predictive distribution, each [`HORIZON`] points.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pub samples: Option<Vec<[Point; HORIZON]>>,
        /// Optional per-point 3x3 covariance, row-major.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pub cov: Option<Vec<[f64; 9]>>,
        /// Wall-clock time the window was emitted, ns (copied from the window).
        pub window_created_ns: i64,
        /// Wall-clock time the prediction was made, ns.
        pub predicted_ns: i64,
    }
}

impl Message for Prediction {
    const SCHEMA: &'static str = "touchdown.prediction.v1";
}

table! {
    #[table(name = "score", version = 1, wall = scored_ns)]
    /// The discriminator's score of one trajectory: a window's observed points followed by a model's
    /// prediction, or by what really happened (`model = "truth"`). A logit: real scores high.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    pub struct Score {
        #[schemars(regex(pattern = ID_PATTERN))]
        pub site: String,
        #[schemars(regex(pattern = ID_PATTERN))]
        pub vehicle: String,
        /// Whose continuation was scored: a model name, or `truth`.
        #[schemars(regex(pattern = ID_PATTERN))]
        pub model: String,
        /// Version of the discriminator.
        pub scorer: String,
        pub window_seq: u64,
        pub t_last_ns: i64,
        pub score: f64,
        pub window_created_ns: i64,
        pub scored_ns: i64,
    }
}

impl Message for Score {
    const SCHEMA: &'static str = "touchdown.score.v1";
}

/// How a prediction was judged against what really followed it.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The ten points that followed were all there: `errors` has them.
    Evaluated,
    /// They never all came (the flight ended, a gap restarted the track).
    Incomplete,
    /// Its window was never seen, so neither was its track.
    Orphan,
}

impl Outcome {
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Evaluated => "evaluated",
            Outcome::Incomplete => "incomplete",
            Outcome::Orphan => "orphan",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        [Outcome::Evaluated, Outcome::Incomplete, Outcome::Orphan]
            .into_iter()
            .find(|o| o.name() == s)
    }
}

/// Stored as its name (`evaluated`, `incomplete`, `orphan`).
impl Column for Outcome {
    fn fields(name: &str) -> Vec<Field> {
        String::fields(name)
    }
    fn arrays(values: &[&Self]) -> Vec<ArrayRef> {
        vec![std::sync::Arc::new(
            arrow_array::StringArray::from_iter_values(values.iter().map(|o| o.name())),
        )]
    }
    fn read(batch: &RecordBatch, name: &str) -> Result<Vec<Self>, ColumnError> {
        let a = super::column::typed::<arrow_array::StringArray>(batch, name, "utf8")?;
        (0..batch.num_rows())
            .map(|i| {
                let o = a.value(i);
                Outcome::parse(o)
                    .ok_or_else(|| ColumnError::value(i, name, format!("{o:?} is no outcome")))
            })
            .collect()
    }
}

/// A prediction's per-point 3x3 covariances: one nullable `list<double>` column of
/// [`HORIZON`] × 9 numbers (`[k][row][col]`).
impl Column for Option<Vec<[f64; 9]>> {
    fn fields(name: &str) -> Vec<Field> {
        vec![list_field(name)]
    }
    fn arrays(values: &[&Self]) -> Vec<ArrayRef> {
        vec![flat_list(values.iter().map(|c| {
            c.as_ref().map(|c| c.iter().flatten().copied().collect())
        }))]
    }
    fn read(batch: &RecordBatch, name: &str) -> Result<Vec<Self>, ColumnError> {
        read_parts::<9>(batch, name, Some(HORIZON))
    }
}

table! {
    #[table(name = "error", version = 1, wall = judged_ns)]
    /// One prediction judged against what really followed it (stage `error`), on
    /// `touchdown/<site>/error/<model>/<vehicle>` and in the Parquet table `error`.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    pub struct PredictionError {
        #[schemars(regex(pattern = ID_PATTERN))]
        pub site: String,
        #[schemars(regex(pattern = ID_PATTERN))]
        pub vehicle: String,
        pub frame: String,
        #[schemars(regex(pattern = ID_PATTERN))]
        pub model: String,
        pub model_version: String,
        pub window_seq: u64,
        pub t_last_ns: i64,
        #[schemars(extend("exclusiveMinimum" = 0))]
        pub dt: f64,
        pub outcome: Outcome,
        /// Per point k = 1..10, the distance of prediction and truth (evaluated only).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pub errors: Option<[f64; HORIZON]>,
        /// Per point, prediction minus truth on each axis (evaluated only).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        [column = "diff_"]
        pub diffs: Option<[Point; HORIZON]>,
        /// What really followed, resampled at `dt` (evaluated only).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        [column = "truth_"]
        pub truth: Option<[Point; HORIZON]>,
        pub window_created_ns: i64,
        pub predicted_ns: i64,
        /// Wall-clock time the truth was complete and the prediction judged, ns.
        pub judged_ns: i64,
    }
}

impl Message for PredictionError {
    const SCHEMA: &'static str = "touchdown.error.v1";
}

table! {
    #[table(name = "accuracy", version = 1, wall = at_ns)]
    /// One model's accuracy over a span of a run (stage `accuracy`), every few seconds on
    /// `touchdown/<site>/accuracy/<model>` and in the Parquet table `accuracy`.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    pub struct Accuracy {
        #[schemars(regex(pattern = ID_PATTERN))]
        pub site: String,
        #[schemars(regex(pattern = ID_PATTERN))]
        pub model: String,
        /// `since_start`, or `recent` (the last `seconds`).
        #[schemars(extend("enum" = ["since_start", "recent"]))]
        pub span: String,
        /// Seconds the span covers: since the first judged prediction, or the configured window.
        #[schemars(range(min = 0.0))]
        pub seconds: f64,
        /// Judged predictions in the span, by outcome.
        pub predictions: u64,
        pub evaluated: u64,
        pub incomplete: u64,
        pub orphan: u64,
        /// Per point k = 1..10, the mean error of the evaluated ones (none evaluated: absent).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pub per_point: Option<[f64; HORIZON]>,
        /// Their average displacement error: the mean of `per_point`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pub ade: Option<f64>,
        pub at_ns: i64,
    }
}

impl Message for Accuracy {
    const SCHEMA: &'static str = "touchdown.accuracy.v1";
}

table! {
    #[table(name = "alert", version = 1, wall = alerted_ns)]
    /// A surprise alert (stage `surprise`): the real future of a window was more surprising under a
    /// model's samples than `alpha` of normal training windows, on `touchdown/<site>/alert/<vehicle>`
    /// and in the Parquet table `alert`. Both scores are given; `score` names the one that decided.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    pub struct Alert {
        #[schemars(regex(pattern = ID_PATTERN))]
        pub site: String,
        #[schemars(regex(pattern = ID_PATTERN))]
        pub vehicle: String,
        /// The model whose samples the future was judged under, e.g. `gan`.
        #[schemars(regex(pattern = ID_PATTERN))]
        pub model: String,
        pub model_version: String,
        pub window_seq: u64,
        /// `t_last_ns` of that window; its future ended at `t_last_ns + 10·dt`.
        pub t_last_ns: i64,
        #[schemars(extend("exclusiveMinimum" = 0))]
        pub dt: f64,
        /// `energy` or `discriminator`.
        #[schemars(extend("enum" = ["energy", "discriminator"]))]
        pub score: String,
        /// The deciding score's p-value against normal training windows.
        #[schemars(range(min = 0.0, max = 1.0))]
        pub p_value: f64,
        #[schemars(range(min = 0.0, max = 1.0))]
        pub alpha: f64,
        /// The truth's energy ratio among the samples (about 1 when it is like them), its p-value.
        pub energy: f64,
        #[schemars(range(min = 0.0, max = 1.0))]
        pub energy_p: f64,
        /// The discriminator's logit of the window followed by the truth, its p-value.
        pub discriminator: f64,
        #[schemars(range(min = 0.0, max = 1.0))]
        pub discriminator_p: f64,
        pub window_created_ns: i64,
        pub alerted_ns: i64,
    }
}

impl Message for Alert {
    const SCHEMA: &'static str = "touchdown.alert.v1";
}

table! {
    #[table(name = "conflict", version = 1, wall = assessed_ns)]
    /// A pair of vehicles judged against the well-clear volume by one model (stage `conflict`),
    /// on `touchdown/<site>/conflict/<vehicle_a>/<vehicle_b>` (`vehicle_a < vehicle_b`) when its
    /// level changes, at most every `every` seconds while a conflict lasts, and at its end.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    pub struct Conflict {
        #[schemars(regex(pattern = ID_PATTERN))]
        pub site: String,
        #[schemars(regex(pattern = ID_PATTERN))]
        pub vehicle_a: String,
        #[schemars(regex(pattern = ID_PATTERN))]
        pub vehicle_b: String,
        /// Whose predictions were judged: `cv` (the DAIDALUS state projection) or a model with
        /// samples.
        #[schemars(regex(pattern = ID_PATTERN))]
        pub model: String,
        /// Vehicle time of the assessment, ns: the newer prediction's `t_last_ns`.
        pub t_ns: i64,
        /// Step of the predictions, s; step k is at `t_ns + (k + 1)·dt`.
        #[schemars(extend("exclusiveMinimum" = 0))]
        pub dt: f64,
        /// Probability of a loss of separation within the horizon (0 or 1 for `cv`).
        #[schemars(range(min = 0.0, max = 1.0))]
        pub probability: f64,
        /// Its standard error over the sample pairs (0 for `cv`).
        #[schemars(range(min = 0.0))]
        pub probability_se: f64,
        /// Per step k = 1..10, the probability of a violation at that step.
        pub per_step: Option<[f64; HORIZON]>,
        /// Vehicle time of the first predicted violation (`cv`: of the projection, within the
        /// lookahead; a sampled model: the first step whose probability reaches `p_alert`), ns.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pub t_violation_ns: Option<i64>,
        /// `none`, or the name of the site's alert level it reached (e.g. `caution`, `warning`).
        #[schemars(regex(pattern = ID_PATTERN))]
        pub level: String,
        /// Host wall-clock time of the assessment, ns.
        pub assessed_ns: i64,
    }
}

impl Message for Conflict {
    const SCHEMA: &'static str = "touchdown.conflict.v1";
}

/// End of stream from one producer on one topic, published on the topic's root key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EndOfStream {
    /// Component id of the producer that has finished.
    #[schemars(regex(pattern = ID_PATTERN))]
    pub producer: String,
}

impl Message for EndOfStream {
    const SCHEMA: &'static str = "touchdown.eos.v1";
}

/// A producer's start-up probe, published on its topic's root until every consumer has answered
/// it on [`crate::bus::topic::ready_key`]: an answer proves the data route from producer to
/// consumer, which a liveliness token only suggests. Told apart from end of stream by its
/// encoding, and by its field: a subscriber that ignores encodings and reads every root-key
/// payload as end of stream rejects it as malformed instead of ending the input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Probe {
    /// Component id of the producer that is starting.
    #[schemars(regex(pattern = ID_PATTERN))]
    pub probe_from: String,
}

impl Message for Probe {
    const SCHEMA: &'static str = "touchdown.probe.v1";
}

/// A component's counters, published every second on `touchdown/<site>/stats/<component>` (the
/// wiring monitor's input: `touchdown watch`). Never on a data topic, never blocking.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Stats {
    #[schemars(regex(pattern = ID_PATTERN))]
    pub site: String,
    #[schemars(regex(pattern = ID_PATTERN))]
    pub component: String,
    /// The component's `type` in the pipeline file.
    #[serde(rename = "type")]
    pub type_name: String,
    /// Messages taken from its inputs, and published on its output, so far.
    pub received: u64,
    pub sent: u64,
    /// Dropped messages by reason.
    pub dropped: std::collections::BTreeMap<String, u64>,
    /// The same drops by vehicle, where the component knows it (live sources).
    #[serde(default)]
    pub dropped_by_vehicle:
        std::collections::BTreeMap<String, std::collections::BTreeMap<String, u64>>,
    /// Messages waiting in its input queue now, and the queue's length.
    pub queue: u64,
    pub queue_capacity: u64,
    /// Seconds since it started.
    pub running_s: f64,
    /// The last snapshot, sent when it has ended.
    pub ended: bool,
    /// Host wall clock of the snapshot, ns.
    pub at_ns: i64,
    /// The edge machine it runs on, when the pipeline names one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(regex(pattern = ID_PATTERN))]
    pub host: Option<String>,
    /// How far behind its newest input it is, in seconds (see `Probe::lag`).
    #[serde(default)]
    #[schemars(range(min = 0.0))]
    pub lag_s: f64,
}

impl Message for Stats {
    const SCHEMA: &'static str = "touchdown.stats.v1";
}

/// Host wall-clock time, ns since the Unix epoch.
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// Calls macro `$m` with every data message kind (each a `table!` struct with a
/// [`Message`] impl): the one list of kinds, from which [`AnyMessage`], [`Outgoing`], [`Kind`],
/// the [`Data`] impls and the generated schema files are made. A new kind is one more name here.
macro_rules! with_data_kinds {
    ($m:ident) => {
        $m! {
            Position,
            Window,
            Prediction,
            Score,
            PredictionError,
            Accuracy,
            Alert,
            Conflict
        }
    };
}
pub(crate) use with_data_kinds;

/// The data messages (not the control ones): what components send and receive.
pub trait Data: Message + Clone {
    fn outgoing(&self) -> Outgoing<'_>;
    /// The message if `m` is one of this type.
    fn from_any(m: AnyMessage) -> Option<Self>;
}

macro_rules! define_data_kinds {
    ($($kind:ident),* $(,)?) => {
        /// A data message of any kind, owned: what a backend without an encoding hands over.
        // A judgement carries its truth and differences (about 700 bytes); an in-memory delivery
        // is already boxed (`Payload::Value`), so the enum's size costs a copy, not an allocation.
        #[allow(clippy::large_enum_variant)]
        #[derive(Debug, Clone, PartialEq)]
        pub enum AnyMessage {
            $($kind($kind),)*
        }

        /// A data message of any kind, borrowed: what a component publishes.
        #[derive(Debug, Clone, Copy)]
        pub enum Outgoing<'a> {
            $($kind(&'a $kind),)*
        }

        /// The kinds of data message.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub enum Kind {
            $($kind,)*
        }

        impl Kind {
            /// Every kind.
            pub const ALL: &'static [Kind] = &[$(Kind::$kind,)*];

            /// The wire schema id of its messages.
            pub fn schema(self) -> &'static str {
                match self {
                    $(Kind::$kind => <$kind as Message>::SCHEMA,)*
                }
            }

            /// The Parquet table its messages are kept in.
            pub fn table(self) -> &'static str {
                match self {
                    $(Kind::$kind => <$kind as super::table::Row>::TABLE,)*
                }
            }

            /// Decodes wire JSON of this kind.
            pub fn decode(self, bytes: &[u8]) -> Result<AnyMessage, MsgError> {
                match self {
                    $(Kind::$kind => <$kind as Message>::decode(bytes).map(AnyMessage::$kind),)*
                }
            }
        }

        impl AnyMessage {
            /// The message borrowed, to publish it.
            pub fn as_outgoing(&self) -> Outgoing<'_> {
                match self {
                    $(AnyMessage::$kind(m) => Outgoing::$kind(m),)*
                }
            }

            pub fn kind(&self) -> Kind {
                match self {
                    $(AnyMessage::$kind(_) => Kind::$kind,)*
                }
            }

            pub fn schema(&self) -> &'static str {
                self.kind().schema()
            }
        }

        impl Outgoing<'_> {
            /// The wire JSON.
            pub fn encode(&self) -> Vec<u8> {
                match self {
                    $(Outgoing::$kind(m) => m.encode(),)*
                }
            }

            pub fn to_owned(&self) -> AnyMessage {
                match self {
                    $(Outgoing::$kind(m) => AnyMessage::$kind((*m).clone()),)*
                }
            }
        }

        $(
            impl Data for $kind {
                fn outgoing(&self) -> Outgoing<'_> {
                    Outgoing::$kind(self)
                }
                fn from_any(m: AnyMessage) -> Option<Self> {
                    match m {
                        AnyMessage::$kind(v) => Some(v),
                        _ => None,
                    }
                }
            }
        )*
    };
}
with_data_kinds!(define_data_kinds);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_reject_key_expression_characters() {
        for bad in ["", "a/b", "a*", "$x", "a b", "a?b", "a#b", "@x", ".hidden"] {
            assert!(validate_id("vehicle", bad).is_err(), "{bad:?} accepted");
        }
        for good in ["automatic_2", "uas-7", "T.1"] {
            validate_id("vehicle", good).unwrap();
        }
        let e = validate_id("vehicle", "a/b").unwrap_err().to_string();
        assert!(e.contains("'/'") && e.contains("a/b"), "{e}");
    }

    /// The fields a message serialises to are those its wire schema lists.
    fn check_schema<M: Message>(m: &M) {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(format!("schemas/wire/{}.schema.json", M::SCHEMA));
        let schema: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(schema["$id"], M::SCHEMA);
        let props: std::collections::BTreeSet<&str> = schema["properties"]
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.as_str())
            .collect();
        let required: std::collections::BTreeSet<&str> = schema["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        let v = serde_json::to_value(m).unwrap();
        let have: std::collections::BTreeSet<&str> =
            v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
        assert!(
            have.is_subset(&props),
            "{}: fields {have:?} not all in {props:?}",
            M::SCHEMA
        );
        assert!(
            required.is_subset(&have),
            "{}: required {required:?} not all in {have:?}",
            M::SCHEMA
        );
    }

    #[test]
    fn wire_schemas_describe_the_messages() {
        let w = Window {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "f".into(),
            dt: 0.1,
            max_gap: 0.5,
            points: [[0.0; 3]; HORIZON],
            t_last_ns: 0,
            seq: 0,
            track: 0,
            created_ns: 0,
        };
        check_schema(&w);
        let p = Prediction {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "f".into(),
            model: "cv".into(),
            model_version: "1".into(),
            window_seq: 0,
            t_last_ns: 0,
            dt: 0.1,
            points: [[0.0; 3]; HORIZON],
            samples: Some(vec![[[0.0; 3]; HORIZON]]),
            cov: Some(vec![[0.0; 9]; HORIZON]),
            window_created_ns: 0,
            predicted_ns: 0,
        };
        check_schema(&p);
        check_schema(&Prediction {
            samples: None,
            cov: None,
            ..p
        });
        check_schema(&EndOfStream {
            producer: "x".into(),
        });
        check_schema(&Probe {
            probe_from: "x".into(),
        });
        let judged = PredictionError {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            model: "cv".into(),
            model_version: "cv-1".into(),
            window_seq: 3,
            t_last_ns: 4,
            dt: 0.1,
            outcome: Outcome::Evaluated,
            errors: Some([0.5; HORIZON]),
            diffs: Some([[0.1, -0.2, 0.3]; HORIZON]),
            truth: Some([[1.0, 2.0, 3.0]; HORIZON]),
            window_created_ns: 5,
            predicted_ns: 6,
            judged_ns: 7,
        };
        check_schema(&judged);
        check_schema(&PredictionError {
            outcome: Outcome::Orphan,
            errors: None,
            diffs: None,
            truth: None,
            ..judged
        });
        let acc = Accuracy {
            site: "s".into(),
            model: "cv".into(),
            span: "since_start".into(),
            seconds: 12.5,
            predictions: 4,
            evaluated: 3,
            incomplete: 1,
            orphan: 0,
            per_point: Some([0.25; HORIZON]),
            ade: Some(0.25),
            at_ns: 9,
        };
        check_schema(&acc);
        check_schema(&Accuracy {
            per_point: None,
            ade: None,
            ..acc
        });
        check_schema(&Alert {
            site: "s".into(),
            vehicle: "v".into(),
            model: "gan".into(),
            model_version: "gan-1".into(),
            window_seq: 3,
            t_last_ns: 4,
            dt: 0.1,
            score: "energy".into(),
            p_value: 0.001,
            alpha: 0.01,
            energy: 4.5,
            energy_p: 0.001,
            discriminator: -2.0,
            discriminator_p: 0.2,
            window_created_ns: 5,
            alerted_ns: 6,
        });
        check_schema(&Stats {
            site: "s".into(),
            component: "c".into(),
            type_name: "window".into(),
            received: 1,
            sent: 2,
            dropped: [("jump".to_string(), 3)].into(),
            dropped_by_vehicle: [("v".to_string(), [("jump".to_string(), 3)].into())].into(),
            queue: 0,
            queue_capacity: 1024,
            running_s: 1.5,
            ended: false,
            at_ns: 0,
            host: Some("edge".into()),
            lag_s: 0.25,
        });
    }

    /// Both go to a topic's root key: a reader that decodes every root payload as end of stream
    /// (an older build, a client ignoring encodings) must not take a probe for one.
    #[test]
    fn a_probe_never_decodes_as_end_of_stream() {
        let probe = Probe {
            probe_from: "window".into(),
        };
        assert_eq!(Probe::decode(&probe.encode()).unwrap(), probe);
        assert!(EndOfStream::decode(&probe.encode()).is_err());
        let eos = EndOfStream {
            producer: "window".into(),
        };
        assert!(Probe::decode(&eos.encode()).is_err());
    }

    #[test]
    fn position_round_trips_and_rejects_unknown_fields() {
        let p = Position {
            site: "s".into(),
            vehicle: "v".into(),
            source: "src".into(),
            frame: "site-enu".into(),
            t_ns: 1,
            recv_ns: 2,
            seq: 3,
            track: 0,
            end_of_track: false,
            x: 0.1,
            y: -1e-300,
            z: 12345.678901234567,
        };
        check_schema(&p);
        let back = Position::decode(&p.encode()).unwrap();
        assert_eq!(back, p);
        let err = Position::decode(br#"{"site":"s"}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("touchdown.position.v2"), "{err}");
    }
}
