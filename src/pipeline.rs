//! Pipeline files: which components run, with what config, connected by which topics.
//!
//! ```toml
//! site = "demo"                 # first key chunk after touchdown/
//! [bus]                         # optional, see bus::BusConfig
//! listen = ["tcp/127.0.0.1:7447"]
//! [[sources]]
//! id = "replay"                 # unique; names the process in `touchdown stage replay`
//! type = "replay"               # src/sources/replay.rs
//! output = "position"
//! path = "../data/demo/flights.parquet"   # relative paths are relative to this file
//! [[stages]]
//! id = "window"
//! type = "window"               # src/stages/window.rs
//! input = "position"
//! output = "window"
//! [[stages]]                   # a stage joining several topics lists them
//! id = "score"
//! type = "score"
//! inputs = ["window", "prediction/cv"]
//! output = "score"
//! [[sinks]]
//! id = "parquet"
//! type = "parquet"              # src/sinks/parquet.rs
//! inputs = ["position", "window"]
//! ```
//! Loading checks everything it can before any component starts and reports every problem with
//! its location (`file:line:col`).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::Deserialize;
use thiserror::Error;
use toml::Spanned;

use crate::bus::routed::Routes;
use crate::bus::shm_payload::{MAX_SAMPLES, has_layout};
use crate::bus::{BusConfig, Topic, Transport};
use crate::component::spec::{Registration, Spec, parse_config};
use crate::component::{BuildCx, BuildError, Component, UpstreamDt};
use crate::core::msg::validate_id;

mod hosts;
pub use hosts::HostConfig;

pub use crate::component::spec::Role;

/// Every component type there is: each registry lists its layer's types.
const REGISTRY: &[&[Registration]] = &[
    crate::sources::REGISTRY,
    crate::stages::REGISTRY,
    crate::sinks::REGISTRY,
];

/// One component of a pipeline.
#[derive(Debug, Clone)]
pub struct Entry {
    pub id: String,
    pub role: Role,
    pub type_name: String,
    pub inputs: Vec<Topic>,
    pub output: Option<Topic>,
    /// The edge machine it runs on (a label): links between components of one host may take
    /// shared memory (`[bus] local`).
    pub host: Option<String>,
    /// Its typed config, which answers for its type (consumes, emits, joins, builds).
    pub config: Arc<dyn Spec>,
    pub location: Location,
}

/// `file:line:col` of something in a pipeline file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    pub file: PathBuf,
    pub line: usize,
    pub col: usize,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}", self.file.display(), self.line, self.col)
    }
}

/// One thing wrong with a pipeline file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    pub location: Location,
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.location, self.message)
    }
}

#[derive(Debug, Error)]
pub enum PipelineError {
    #[error("cannot read pipeline {path}: {why}")]
    Read { path: PathBuf, why: String },
    #[error("{path}: {why}")]
    Syntax { path: PathBuf, why: String },
    #[error("{}", list(.0))]
    Invalid(Vec<Problem>),
    #[error("bad --set {0:?}: expected ID.KEY=VALUE, bus.KEY=VALUE or site=VALUE")]
    BadOverride(String),
}

fn list(problems: &[Problem]) -> String {
    let lines: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
    format!(
        "{} problem(s) in pipeline:\n{}",
        problems.len(),
        lines.join("\n")
    )
}

/// A checked pipeline.
#[derive(Debug, Clone)]
pub struct Pipeline {
    pub path: PathBuf,
    pub base_dir: PathBuf,
    pub site: String,
    pub bus: BusConfig,
    pub components: Vec<Entry>,
    /// The placement over edge machines (`[hosts.<name>]`), empty when there is none.
    pub hosts: BTreeMap<String, HostConfig>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPipeline {
    site: Spanned<String>,
    #[serde(default)]
    bus: Option<Spanned<toml::Table>>,
    #[serde(default)]
    sources: Vec<Spanned<toml::Table>>,
    #[serde(default)]
    stages: Vec<Spanned<toml::Table>>,
    #[serde(default)]
    sinks: Vec<Spanned<toml::Table>>,
    #[serde(default)]
    hosts: Option<Spanned<toml::Table>>,
}

/// A `--set` override: `ID.KEY=VALUE`, `bus.KEY=VALUE` or `site=VALUE`.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub target: Option<String>,
    pub key: String,
    pub value: toml::Value,
}

impl std::str::FromStr for Override {
    type Err = PipelineError;
    fn from_str(s: &str) -> Result<Self, PipelineError> {
        let bad = || PipelineError::BadOverride(s.to_string());
        let (lhs, rhs) = s.split_once('=').ok_or_else(bad)?;
        let (target, key) = match lhs.split_once('.') {
            Some((t, k)) if !t.is_empty() && !k.is_empty() => (Some(t.to_string()), k.to_string()),
            None if lhs == "site" => (None, lhs.to_string()),
            _ => return Err(bad()),
        };
        // A TOML value if it parses as one (numbers, booleans, arrays, quoted strings), else a string.
        let value = toml::from_str::<toml::Table>(&format!("v = {rhs}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(rhs.to_string()));
        Ok(Override { target, key, value })
    }
}

impl Pipeline {
    /// Reads, overrides and checks a pipeline file.
    pub fn load(path: &Path, overrides: &[Override]) -> Result<Self, PipelineError> {
        let text = std::fs::read_to_string(path).map_err(|e| PipelineError::Read {
            path: path.to_path_buf(),
            why: e.to_string(),
        })?;
        Self::parse(&text, path, overrides)
    }

    /// Parses and checks pipeline text; `path` names it in messages and anchors relative paths.
    pub fn parse(text: &str, path: &Path, overrides: &[Override]) -> Result<Self, PipelineError> {
        let mut raw: RawPipeline = toml::from_str(text).map_err(|e| PipelineError::Syntax {
            path: path.to_path_buf(),
            why: e.to_string(),
        })?;
        let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let base_dir = if base_dir.as_os_str().is_empty() {
            PathBuf::from(".")
        } else {
            base_dir
        };
        let at = |span: std::ops::Range<usize>| location(path, text, span.start);
        let mut problems = Vec::new();

        apply_overrides(&mut raw, overrides, &mut problems, &at(0..0))?;

        let site = raw.site.get_ref().clone();
        if let Err(e) = validate_id("site", &site) {
            problems.push(Problem {
                location: at(raw.site.span()),
                message: e.to_string(),
            });
        }
        let bus = match raw.bus.take() {
            None => BusConfig::default(),
            Some(t) => {
                let loc = at(t.span());
                match toml::Value::Table(t.into_inner()).try_into::<BusConfig>() {
                    Ok(b) => {
                        for m in b.problems() {
                            problems.push(Problem {
                                location: loc.clone(),
                                message: format!("[bus]: {m}"),
                            });
                        }
                        b
                    }
                    Err(e) => {
                        problems.push(Problem {
                            location: loc,
                            message: format!("[bus]: {}", e.message()),
                        });
                        BusConfig::default()
                    }
                }
            }
        };

        let mut components = Vec::new();
        for (role, tables) in [
            (Role::Source, std::mem::take(&mut raw.sources)),
            (Role::Stage, std::mem::take(&mut raw.stages)),
            (Role::Sink, std::mem::take(&mut raw.sinks)),
        ] {
            for (i, t) in tables.into_iter().enumerate() {
                let loc = at(t.span());
                match parse_entry(role, t.into_inner(), loc.clone()) {
                    Ok((entry, mut msgs)) => {
                        problems.extend(msgs.drain(..).map(|m| Problem {
                            location: loc.clone(),
                            message: format!("{} {:?}: {m}", role.section(), entry.id),
                        }));
                        components.push(entry);
                    }
                    Err(msgs) => problems.extend(msgs.into_iter().map(|m| Problem {
                        location: loc.clone(),
                        message: format!("{}[{i}]: {m}", role.section()),
                    })),
                }
            }
        }
        problems.extend(check_wiring(path, &components));
        let mut bus = bus;
        if let Some(dir) = &bus.certs {
            bus.certs = Some(base_dir.join(dir));
        }
        let hosts = parse_hosts(raw.hosts.take(), &mut components, &at, &mut problems);
        let p = Pipeline {
            path: path.to_path_buf(),
            base_dir,
            site,
            bus,
            components,
            hosts,
        };
        problems.extend(p.check_links());
        if !problems.is_empty() {
            return Err(PipelineError::Invalid(problems));
        }
        Ok(p)
    }

    /// The bus of host `name`'s processes (`[hosts.<name>]`), connected to `router` instead of
    /// the host's own router endpoints when it is not empty.
    pub fn host_bus(&self, name: &str, router: &[String]) -> Result<BusConfig, PipelineError> {
        let h = self.hosts.get(name).ok_or_else(|| {
            let known: Vec<&String> = self.hosts.keys().collect();
            PipelineError::Invalid(vec![Problem {
                location: Location {
                    file: self.path.clone(),
                    line: 1,
                    col: 1,
                },
                message: format!("no [hosts.{name}] (hosts: {known:?})"),
            }])
        })?;
        let bus = hosts::bus_of(&self.bus, name, h, router);
        let problems: Vec<Problem> = bus
            .problems()
            .into_iter()
            .map(|m| Problem {
                location: Location {
                    file: self.path.clone(),
                    line: 1,
                    col: 1,
                },
                message: format!("[hosts.{name}] bus: {m}"),
            })
            .collect();
        if !problems.is_empty() {
            return Err(PipelineError::Invalid(problems));
        }
        Ok(bus)
    }

    pub fn entry(&self, id: &str) -> Option<&Entry> {
        self.components.iter().find(|e| e.id == id)
    }

    /// Ids of the components producing `topic`.
    pub fn producers(&self, topic: &Topic) -> BTreeSet<String> {
        self.components
            .iter()
            .filter(|e| e.output.as_ref() == Some(topic))
            .map(|e| e.id.clone())
            .collect()
    }

    /// Ids of the components consuming `topic`.
    pub fn consumers(&self, topic: &Topic) -> BTreeSet<String> {
        self.components
            .iter()
            .filter(|e| e.inputs.contains(topic))
            .map(|e| e.id.clone())
            .collect()
    }

    /// The hosts the producers and consumers of `topic` name (`None`: no host named).
    fn hosts_of(&self, topic: &Topic) -> BTreeSet<Option<&str>> {
        self.components
            .iter()
            .filter(|e| e.output.as_ref() == Some(topic) || e.inputs.contains(topic))
            .map(|e| e.host.as_deref())
            .collect()
    }

    /// The transport of `topic` between `touchdown stage` processes: the `[bus.links]`
    /// override, else `[bus] local` if every producer and consumer is on one host, else zenoh.
    pub fn transport(&self, topic: &Topic) -> Transport {
        if !has_layout(topic) {
            return Transport::Zenoh;
        }
        if let Some(t) = self.bus.links.get(&topic.to_string()) {
            return *t;
        }
        if self.bus.local == Transport::Iceoryx2 && self.hosts_of(topic).len() <= 1 {
            Transport::Iceoryx2
        } else {
            Transport::Zenoh
        }
    }

    /// Every topic a process running `only` (or every component) reads or writes, with its
    /// transport between stage processes, and who reads and writes what.
    pub fn routes(&self, only: Option<&str>) -> Routes {
        let mut r = Routes::default();
        for e in &self.components {
            r.inputs.insert(e.id.clone(), e.inputs.clone());
            if let Some(t) = &e.output {
                r.outputs.insert(e.id.clone(), t.clone());
            }
            if only.is_none_or(|id| id == e.id) {
                for t in e.inputs.iter().chain(&e.output) {
                    r.topics.insert(t.clone(), self.transport(t));
                }
            }
        }
        r
    }

    /// The topics whose every producer and consumer is among `ids`: a process running those
    /// components keeps them inside itself.
    pub fn in_process_topics(&self, ids: &BTreeSet<String>) -> BTreeSet<Topic> {
        self.components
            .iter()
            .filter(|e| ids.contains(&e.id))
            .flat_map(|e| e.inputs.iter().chain(&e.output))
            .filter(|t| {
                self.producers(t)
                    .iter()
                    .chain(&self.consumers(t))
                    .all(|c| ids.contains(c))
            })
            .cloned()
            .collect()
    }

    /// Applications outside the pipeline that `entry` waits for before it starts (a gateway's
    /// `wait_for`): liveliness tokens on the site's health keys.
    pub fn external_consumers(&self, entry: &Entry) -> BTreeSet<String> {
        entry.config.wait_for().iter().cloned().collect()
    }

    /// Links whose transport cannot work as configured.
    fn check_links(&self) -> Vec<Problem> {
        let top = Location {
            file: self.path.clone(),
            line: 1,
            col: 1,
        };
        let mut out = Vec::new();
        for (name, t) in &self.bus.links {
            let Ok(topic) = name.parse::<Topic>() else {
                continue;
            };
            if self.producers(&topic).is_empty() {
                out.push(Problem {
                    location: top.clone(),
                    message: format!("[bus.links]: no component produces {topic}"),
                });
            }
            if *t == Transport::Iceoryx2 && !has_layout(&topic) {
                out.push(Problem {
                    location: top.clone(),
                    message: format!(
                        "[bus.links]: {topic} = \"iceoryx2\" but {topic} has no shared-memory layout: it travels over zenoh"
                    ),
                });
            }
            let hosts = self.hosts_of(&topic);
            if *t == Transport::Iceoryx2 && hosts.len() > 1 {
                out.push(Problem {
                    location: top.clone(),
                    message: format!(
                        "[bus.links]: {topic} = \"iceoryx2\" but its components are on hosts {hosts:?}: shared memory reaches only one host"
                    ),
                });
            }
        }
        for e in &self.components {
            if e.config.forwards_shared_memory() {
                for t in &e.inputs {
                    if self.transport(t) != Transport::Iceoryx2 {
                        out.push(Problem {
                            location: e.location.clone(),
                            message: format!(
                                "sinks {:?}: {t} travels over zenoh already; a gateway forwards shared-memory links only (set [bus] local = \"iceoryx2\", or drop the input)",
                                e.id
                            ),
                        });
                    }
                }
            }
            if let Some(t) = &e.output
                && self.transport(t) == Transport::Iceoryx2
                && let Some(n) = e.config.samples()
                && n > MAX_SAMPLES
            {
                out.push(Problem {
                    location: e.location.clone(),
                    message: format!(
                        "stages {:?}: samples = {n}, but {t} travels over iceoryx2, whose predictions hold at most {MAX_SAMPLES}",
                        e.id
                    ),
                });
            }
        }
        out
    }

    /// The dt of the window stage(s) producing `entry`'s first input.
    fn upstream_dt(&self, entry: &Entry) -> UpstreamDt {
        let Some(input) = entry.inputs.first() else {
            return UpstreamDt::None;
        };
        let dts: Vec<f64> = self
            .components
            .iter()
            .filter(|e| e.output.as_ref() == Some(input))
            .filter_map(|e| e.config.output_dt())
            .collect();
        match dts.as_slice() {
            [] => UpstreamDt::None,
            [dt, rest @ ..] if rest.iter().all(|d| d == dt) => UpstreamDt::Known(*dt),
            _ => UpstreamDt::Disagree(dts),
        }
    }

    /// What `build()` of `entry` is told.
    pub fn build_cx<'a>(&'a self, entry: &'a Entry) -> BuildCx<'a> {
        BuildCx {
            base_dir: &self.base_dir,
            site: &self.site,
            id: &entry.id,
            type_name: &entry.type_name,
            inputs: &entry.inputs,
            output: entry.output.as_ref(),
            upstream_dt: self.upstream_dt(entry),
        }
    }

    /// Builds one component. Opens no bus and writes nothing.
    pub fn build(&self, entry: &Entry) -> Result<Box<dyn Component>, BuildError> {
        let cx = self.build_cx(entry);
        entry.config.component(&cx)
    }

    /// Builds every component (as `touchdown check` does) and lists what refuses to, each at
    /// its component's place in the file.
    pub fn build_problems(&self) -> Vec<Problem> {
        self.components
            .iter()
            .filter_map(|e| {
                self.build(e).err().map(|err| Problem {
                    location: e.location.clone(),
                    message: format!("{} {:?}: {err}", e.role.section(), e.id),
                })
            })
            .collect()
    }
}

fn apply_overrides(
    raw: &mut RawPipeline,
    overrides: &[Override],
    problems: &mut Vec<Problem>,
    top: &Location,
) -> Result<(), PipelineError> {
    for o in overrides {
        match o.target.as_deref() {
            None => match o.value.as_str() {
                Some(s) => raw.site = Spanned::new(0..0, s.to_string()),
                None => return Err(PipelineError::BadOverride(format!("site={}", o.value))),
            },
            Some("bus") => {
                let bus = raw
                    .bus
                    .get_or_insert_with(|| Spanned::new(0..0, toml::Table::new()));
                bus.get_mut().insert(o.key.clone(), o.value.clone());
            }
            Some(id) => {
                let hit = raw
                    .sources
                    .iter_mut()
                    .chain(raw.stages.iter_mut())
                    .chain(raw.sinks.iter_mut())
                    .find(|t| t.get_ref().get("id").and_then(|v| v.as_str()) == Some(id));
                match hit {
                    Some(t) => {
                        t.get_mut().insert(o.key.clone(), o.value.clone());
                    }
                    None => problems.push(Problem {
                        location: top.clone(),
                        message: format!("--set {id}.{}: no component with id {id:?}", o.key),
                    }),
                }
            }
        }
    }
    Ok(())
}

/// The `[hosts]` sections: typed, checked, and each component's `host` set from them.
fn parse_hosts(
    raw: Option<Spanned<toml::Table>>,
    components: &mut [Entry],
    at: &dyn Fn(std::ops::Range<usize>) -> Location,
    problems: &mut Vec<Problem>,
) -> BTreeMap<String, HostConfig> {
    let Some(raw) = raw else {
        return BTreeMap::new();
    };
    let loc = at(raw.span());
    let hosts: BTreeMap<String, HostConfig> = match toml::Value::Table(raw.into_inner()).try_into()
    {
        Ok(h) => h,
        Err(e) => {
            problems.push(Problem {
                location: loc,
                message: format!("[hosts]: {}", e.message()),
            });
            return BTreeMap::new();
        }
    };
    let ids: Vec<&str> = components.iter().map(|e| e.id.as_str()).collect();
    problems.extend(hosts::problems(&hosts, &ids).into_iter().map(|m| Problem {
        location: loc.clone(),
        message: m,
    }));
    let host_of = hosts::host_of(&hosts);
    for e in components.iter_mut() {
        let Some(h) = host_of.get(&e.id) else {
            continue;
        };
        match &e.host {
            Some(own) if own != h => problems.push(Problem {
                location: e.location.clone(),
                message: format!(
                    "{} {:?}: host = {own:?}, but [hosts.{h}] runs it",
                    e.role.section(),
                    e.id
                ),
            }),
            _ => e.host = Some(h.clone()),
        }
    }
    hosts
}

fn take_str(t: &mut toml::Table, key: &str, errs: &mut Vec<String>) -> Option<String> {
    match t.remove(key) {
        None => None,
        Some(toml::Value::String(s)) => Some(s),
        Some(v) => {
            errs.push(format!("`{key}` must be a string, found {}", v.type_str()));
            None
        }
    }
}

fn parse_topic(s: &str, key: &str, errs: &mut Vec<String>) -> Option<Topic> {
    s.parse::<Topic>()
        .map_err(|e| errs.push(format!("`{key}`: {e}")))
        .ok()
}

/// Parses one `[[sources]]`/`[[stages]]`/`[[sinks]]` table. `Err` when it cannot even be
/// typed; `Ok` with messages for problems found after typing.
fn parse_entry(
    role: Role,
    mut t: toml::Table,
    location: Location,
) -> Result<(Entry, Vec<String>), Vec<String>> {
    let mut errs = Vec::new();
    let id = take_str(&mut t, "id", &mut errs);
    let type_name = take_str(&mut t, "type", &mut errs);
    let host = take_str(&mut t, "host", &mut errs);
    if let Some(h) = &host
        && let Err(e) = validate_id("host", h)
    {
        errs.push(e.to_string());
    }
    if id.is_none() {
        errs.push("missing `id`".into());
    }
    if type_name.is_none() {
        errs.push("missing `type`".into());
    }
    let mut inputs = Vec::new();
    let mut output = None;
    match role {
        Role::Source => {}
        // A stage takes `input = "topic"`, or `inputs = [...]` if it joins several.
        Role::Stage if !t.contains_key("inputs") => match take_str(&mut t, "input", &mut errs) {
            Some(s) => inputs.extend(parse_topic(&s, "input", &mut errs)),
            None => errs.push("missing `input`".into()),
        },
        Role::Stage | Role::Sink => match t.remove("inputs") {
            Some(toml::Value::Array(a)) if !a.is_empty() => {
                for v in a {
                    match v.as_str() {
                        Some(s) => inputs.extend(parse_topic(s, "inputs", &mut errs)),
                        None => errs.push("`inputs` must be a list of topic names".into()),
                    }
                }
            }
            _ => errs.push("missing `inputs` (a non-empty list of topics)".into()),
        },
    }
    match role {
        Role::Sink => {
            if t.remove("output").is_some() {
                errs.push("a sink has no `output`".into());
            }
        }
        _ => match take_str(&mut t, "output", &mut errs) {
            Some(s) => output = parse_topic(&s, "output", &mut errs),
            None => errs.push("missing `output`".into()),
        },
    }
    if role == Role::Source && t.remove("input").is_some() {
        errs.push("a source has no `input`".into());
    }
    let (Some(id), Some(type_name)) = (id, type_name) else {
        return Err(errs);
    };
    if let Err(e) = validate_id("component", &id) {
        errs.push(e.to_string());
    }
    let config = match parse_config(REGISTRY, role, &type_name, t) {
        Ok(c) => c,
        Err(e) => {
            errs.push(format!("{:?} (type {type_name:?}): {e}", id));
            return Err(errs);
        }
    };
    let mut msgs = errs;
    msgs.extend(config.problems());
    if role == Role::Stage && inputs.len() > 1 && !config.joins() {
        msgs.push(format!(
            "type {type_name:?} takes one input, not {}",
            inputs.len()
        ));
    }
    let entry = Entry {
        id,
        role,
        type_name,
        inputs,
        output,
        host,
        config,
        location,
    };
    // A topic listed twice would reach the component twice (a sink would write each row twice).
    for (i, t) in entry.inputs.iter().enumerate() {
        if entry.inputs[..i].contains(t) {
            msgs.push(format!("input {t} is listed twice"));
        }
    }
    for t in &entry.inputs {
        if !entry.config.accepts(t) {
            msgs.push(format!(
                "type {:?} cannot take {t} as input",
                entry.type_name
            ));
        }
    }
    if let Some(t) = &entry.output
        && !entry.config.emits(t)
    {
        msgs.push(format!("type {:?} cannot produce {t}", entry.type_name));
    }
    Ok((entry, msgs))
}

fn check_wiring(path: &Path, components: &[Entry]) -> Vec<Problem> {
    let mut out = Vec::new();
    let mut seen: HashMap<&str, &Location> = HashMap::new();
    for e in components {
        if let Some(first) = seen.insert(&e.id, &e.location) {
            out.push(Problem {
                location: e.location.clone(),
                message: format!("duplicate id {:?} (first at line {})", e.id, first.line),
            });
        }
    }
    for e in components {
        for t in &e.inputs {
            if !components.iter().any(|p| p.output.as_ref() == Some(t)) {
                let have: BTreeSet<String> = components
                    .iter()
                    .filter_map(|p| p.output.as_ref().map(|o| o.to_string()))
                    .collect();
                out.push(Problem {
                    location: e.location.clone(),
                    message: format!(
                        "{:?}: input {t} has no producer (produced here: {have:?})",
                        e.id
                    ),
                });
            }
        }
    }
    if components.is_empty() {
        out.push(Problem {
            location: Location {
                file: path.to_path_buf(),
                line: 1,
                col: 1,
            },
            message: "no components".into(),
        });
    }
    out
}

fn location(path: &Path, text: &str, offset: usize) -> Location {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before
        .rsplit('\n')
        .next()
        .map(|l| l.chars().count())
        .unwrap_or(0)
        + 1;
    Location {
        file: path.to_path_buf(),
        line,
        col,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small pipeline over shared memory, with extra `[bus]` lines, an extra component and
    /// the cv stage's host.
    fn text(bus: &str, cv_host: &str, extra: &str) -> String {
        format!(
            r#"site = "s"
[bus]
local = "iceoryx2"
{bus}
[[sources]]
id = "src"
type = "simulate"
kind = "linear"
output = "position"
[[stages]]
id = "win"
type = "window"
input = "position"
output = "window"
dt = 0.1
[[stages]]
id = "cv"
type = "cv"
input = "window"
output = "prediction/cv"
{cv_host}
[[sinks]]
id = "sink"
type = "parquet"
inputs = ["position", "prediction/cv"]
dir = "x"
{extra}"#
        )
    }

    fn parse(t: &str) -> Result<Pipeline, PipelineError> {
        Pipeline::parse(t, Path::new("p.toml"), &[])
    }

    fn problems(t: &str) -> String {
        match parse(t) {
            Ok(_) => panic!("accepted:\n{t}"),
            Err(e) => e.to_string(),
        }
    }

    fn window() -> Topic {
        Topic::Window
    }

    /// A process keeps a topic in itself only when it runs every producer and consumer of it;
    /// `[bus] in_process` parses, and refuses what it does not know.
    #[test]
    fn in_process_topics_are_those_with_every_end_in_the_process() {
        use crate::bus::in_process_config::InProcess;
        let p = parse(&text("", "", "")).unwrap();
        let ids = |v: &[&str]| {
            v.iter()
                .map(|s| s.to_string())
                .collect::<BTreeSet<String>>()
        };
        let all = ids(&["src", "win", "cv", "sink"]);
        assert_eq!(
            p.in_process_topics(&all),
            BTreeSet::from([Topic::Position, window(), cv()])
        );
        // Without the sink, position and prediction/cv have a consumer elsewhere.
        assert_eq!(
            p.in_process_topics(&ids(&["src", "win", "cv"])),
            BTreeSet::from([window()])
        );
        assert!(p.in_process_topics(&ids(&["cv"])).is_empty());
        assert_eq!(p.bus.in_process, InProcess::Direct);
        let z = parse(&text("in_process = \"zenoh\"", "", "")).unwrap();
        assert_eq!(z.bus.in_process, InProcess::Zenoh);
        let e = problems(&text("in_process = \"carrier-pigeon\"", "", ""));
        assert!(e.contains("carrier-pigeon"), "{e}");
    }

    /// `[hosts]` places components and gives each host's processes their bus; every placement
    /// problem is named, and a tls/ router needs certificates.
    #[test]
    fn hosts_place_components_and_make_their_bus() {
        let hosts = r#"
[hosts.pad]
components = ["src"]
router = ["tcp/10.0.0.1:7447"]
[hosts.edge]
components = ["win", "cv", "sink"]
router = ["tcp/10.0.0.1:7447"]
"#;
        let p = parse(&text("", "", hosts)).unwrap();
        assert_eq!(p.entry("cv").unwrap().host.as_deref(), Some("edge"));
        let bus = p.host_bus("pad", &[]).unwrap();
        assert_eq!(
            (bus.mode, bus.connect.as_slice(), bus.identity.as_deref()),
            (
                crate::bus::Mode::Client,
                ["tcp/10.0.0.1:7447".to_string()].as_slice(),
                Some("pad")
            )
        );
        let e = p
            .host_bus("pad", &["tls/10.0.0.1:7447".to_string()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("tls/ needs certs"), "{e}");
        assert!(p.host_bus("ghost", &[]).is_err());
        // cv on two hosts, sink on none, and a host that contradicts a component's own host.
        let bad = hosts
            .replace(r#"["src"]"#, r#"["src", "cv"]"#)
            .replace(r#", "sink""#, "");
        let e = problems(&text("", "host = \"elsewhere\"", &bad));
        assert!(e.contains("\"cv\" is placed on several hosts"), "{e}");
        assert!(e.contains("\"sink\" is placed on no host"), "{e}");
        assert!(e.contains("host = \"elsewhere\""), "{e}");
    }

    fn cv() -> Topic {
        Topic::Prediction { model: "cv".into() }
    }

    #[test]
    fn links_are_local_when_every_end_is_on_one_host() {
        let p = parse(&text("", "", "")).unwrap();
        for t in [Topic::Position, window(), cv()] {
            assert_eq!(p.transport(&t), Transport::Iceoryx2, "{t}");
        }
        // cv on another host: its links cross over zenoh, the position link stays local.
        let p = parse(&text("", "host = \"b\"", "")).unwrap();
        assert_eq!(p.transport(&Topic::Position), Transport::Iceoryx2);
        assert_eq!(p.transport(&window()), Transport::Zenoh);
        assert_eq!(p.transport(&cv()), Transport::Zenoh);
        // Without `local`, zenoh everywhere; an override wins either way.
        let zenoh = text("", "", "").replace("local = \"iceoryx2\"", "");
        assert_eq!(
            parse(&zenoh).unwrap().transport(&window()),
            Transport::Zenoh
        );
        let p = parse(&text("[bus.links]\nwindow = \"zenoh\"", "", "")).unwrap();
        assert_eq!(p.transport(&window()), Transport::Zenoh);
        assert_eq!(p.transport(&cv()), Transport::Iceoryx2);
        let r = p.routes(Some("cv"));
        assert_eq!(
            r.topics.keys().cloned().collect::<Vec<_>>(),
            vec![window(), cv()]
        );
    }

    #[test]
    fn links_that_cannot_work_are_refused() {
        let e = problems(&text(
            "[bus.links]\nwindow = \"iceoryx2\"",
            "host = \"b\"",
            "",
        ));
        assert!(e.contains("shared memory reaches only one host"), "{e}");
        let e = problems(&text("[bus.links]\n\"prediction/x\" = \"zenoh\"", "", ""));
        assert!(e.contains("no component produces prediction/x"), "{e}");
        let e = problems(&text("[bus.links]\nwindows = \"zenoh\"", "", ""));
        assert!(e.contains("links.\"windows\""), "{e}");
        let e = problems(&text("[bus.iceoryx2]\nbuffer = 0", "", ""));
        assert!(e.contains("iceoryx2.buffer must be > 0"), "{e}");
        let e = problems(&text("", "host = \"a/b\"", ""));
        assert!(e.contains("host"), "{e}");
    }

    #[test]
    fn a_gateway_forwards_shared_memory_links_only() {
        let gateway = "[[sinks]]\nid = \"gw\"\ntype = \"gateway\"\ninputs = [\"prediction/cv\"]\n";
        let p = parse(&text("", "", gateway)).unwrap();
        let gw = p.entry("gw").unwrap();
        assert!(p.external_consumers(gw).is_empty());
        let with_app = format!("{gateway}wait_for = [\"app\"]\n");
        let p = parse(&text("", "", &with_app)).unwrap();
        assert_eq!(
            p.external_consumers(p.entry("gw").unwrap()),
            BTreeSet::from(["app".to_string()])
        );
        // cv on another host: prediction/cv is on zenoh already.
        let e = problems(&text("", "host = \"b\"", gateway));
        assert!(e.contains("travels over zenoh already"), "{e}");
    }

    #[test]
    fn more_samples_than_shared_memory_holds_are_refused_on_a_local_link() {
        let gmr = "[[stages]]\nid = \"gmr\"\ntype = \"gmr\"\ninput = \"window\"\noutput = \"prediction/gmr\"\nmodel = \"m.json\"\nsamples = 65\n";
        let e = problems(&text("", "", gmr));
        assert!(e.contains("at most 64"), "{e}");
        let ok = gmr.replace("samples = 65", "samples = 64");
        parse(&text("", "", &ok)).unwrap();
    }

    /// A topic listed twice by one component is refused at the component's place (a sink
    /// obeying it would write each row twice); each kind of wiring mistake is named there.
    #[test]
    fn an_input_listed_twice_is_refused_where_it_is() {
        let t = text("", "", "").replace(
            r#"inputs = ["position", "prediction/cv"]"#,
            r#"inputs = ["position", "prediction/cv", "position"]"#,
        );
        let e = problems(&t);
        let sink_line = t.lines().position(|l| l == "[[sinks]]").unwrap() + 1;
        assert!(
            e.contains(&format!(
                "p.toml:{sink_line}:1: sinks \"sink\": input position is listed twice"
            )),
            "{e}"
        );
        // The same for a joining stage, and a stage's wrong input and output are named by type.
        let score = "[[stages]]\nid = \"sc\"\ntype = \"score\"\ninputs = [\"window\", \"window\"]\noutput = \"score\"\nmodel = \"m\"\n";
        let e = problems(&text("", "", score));
        assert!(
            e.contains("stages \"sc\": input window is listed twice"),
            "{e}"
        );
        let bad = text("", "", "").replace("output = \"prediction/cv\"", "output = \"score\"");
        let e = problems(&bad);
        assert!(e.contains("type \"cv\" cannot produce score"), "{e}");
        let e = problems(&text("", "", "").replace("type = \"cv\"", "type = \"cvv\""));
        // Every registered stage type is offered, in the registry's order.
        let types: Vec<&str> = crate::stages::REGISTRY
            .iter()
            .map(|r| r.type_name)
            .collect();
        assert!(
            types.starts_with(&["window", "cv", "gmr", "gan"]),
            "{types:?}"
        );
        let known = format!(r#"unknown stage type "cvv" (known: {types:?})"#);
        assert!(e.contains(&known), "{e}");
    }
}
