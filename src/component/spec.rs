//! How a component type registers itself: its config implements [`Spec`] (what it can be asked
//! at check time: consumes, emits, joins, carries, builds) and [`Declare`] (its `type` name and
//! role), in the component's own file, as Vector's `impl SourceConfig for …` does. The
//! registries of `sources`, `stages` and `sinks` are lists of [`Registration::of`] lines, and
//! the pipeline's wiring checks ask the trait, never a table of names.

use std::fmt;
use std::sync::Arc;

use serde::de::DeserializeOwned;

use super::context::BuildCx;
use super::{BuildError, Component};
use crate::bus::Topic;

/// Where a component is: a source reads nothing, a stage transforms its input(s), a sink writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Source,
    Stage,
    Sink,
}

impl Role {
    /// The pipeline file's section for this role (`[[sources]]`, …), also its name in messages.
    pub fn section(self) -> &'static str {
        match self {
            Role::Source => "sources",
            Role::Stage => "stages",
            Role::Sink => "sinks",
        }
    }

    /// The role's word in "unknown … type" messages.
    fn noun(self) -> &'static str {
        match self {
            Role::Source => "source",
            Role::Stage => "stage",
            Role::Sink => "sink",
        }
    }
}

/// A component type's typed config, as the pipeline checks and builds it.
pub trait Spec: std::any::Any + fmt::Debug + Send + Sync {
    /// Values the config refuses (each message names the key); empty when it is valid.
    fn problems(&self) -> Vec<String> {
        Vec::new()
    }
    /// Can this component take `t` as an input? None by default (a source): a type that
    /// forgets to say is refused loudly by the wiring check, never wired silently.
    fn accepts(&self, t: &Topic) -> bool {
        let _ = t;
        false
    }
    /// Can this component produce `t`? None by default (a sink).
    fn emits(&self, t: &Topic) -> bool {
        let _ = t;
        false
    }
    /// Does it join several inputs (`inputs = [...]` on a stage)?
    fn joins(&self) -> bool {
        false
    }
    /// Samples each of its predictions carries (predictors that draw them).
    fn samples(&self) -> Option<usize> {
        None
    }
    /// The step of the windows it emits (a window stage's dt).
    fn output_dt(&self) -> Option<f64> {
        None
    }
    /// Applications outside the pipeline it waits for before it starts.
    fn wait_for(&self) -> &[String] {
        &[]
    }
    /// Does it forward shared-memory links onto zenoh (a gateway)?
    fn forwards_shared_memory(&self) -> bool {
        false
    }
    /// Builds the component. Opens no bus and writes nothing.
    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError>;
}

/// A component type's name and role, beside its [`Spec`]; its config is read from the
/// component's table of the pipeline file (`serde`, unknown keys refused by the config).
pub trait Declare: Spec + DeserializeOwned + Sized {
    /// The `type = "…"` of the pipeline file.
    const TYPE: &'static str;
    const ROLE: Role;
}

/// One line of a registry: a component type, and how its config is read.
pub struct Registration {
    pub role: Role,
    pub type_name: &'static str,
    parse: fn(toml::Table) -> Result<Arc<dyn Spec>, String>,
}

impl Registration {
    pub const fn of<T: Declare>() -> Self {
        Self {
            role: T::ROLE,
            type_name: T::TYPE,
            parse: parse_as::<T>,
        }
    }
}

fn parse_as<T: Declare>(t: toml::Table) -> Result<Arc<dyn Spec>, String> {
    toml::Value::Table(t)
        .try_into::<T>()
        .map(|c| Arc::new(c) as Arc<dyn Spec>)
        .map_err(|e| e.message().to_string())
}

/// Reads the config of a `type_name` component of `role` from `registry`.
pub fn parse_config(
    registry: &[&[Registration]],
    role: Role,
    type_name: &str,
    t: toml::Table,
) -> Result<Arc<dyn Spec>, String> {
    let of_role = || {
        registry
            .iter()
            .flat_map(|r| r.iter())
            .filter(move |r| r.role == role)
    };
    match of_role().find(|r| r.type_name == type_name) {
        Some(r) => (r.parse)(t),
        None => {
            let known: Vec<&str> = of_role().map(|r| r.type_name).collect();
            Err(format!(
                "unknown {} type {type_name:?} (known: {known:?})",
                role.noun()
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Probe {
        #[serde(default)]
        n: usize,
    }

    impl Spec for Probe {
        fn problems(&self) -> Vec<String> {
            if self.n > 3 {
                vec![format!("n = {} must be <= 3", self.n)]
            } else {
                Vec::new()
            }
        }
        fn accepts(&self, t: &Topic) -> bool {
            *t == Topic::Window
        }
        fn emits(&self, t: &Topic) -> bool {
            *t == Topic::Score
        }
        fn component(&self, _cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
            Err(BuildError::OutputNaming {
                type_name: "probe".into(),
            })
        }
    }

    impl Declare for Probe {
        const TYPE: &'static str = "probe";
        const ROLE: Role = Role::Stage;
    }

    const REGISTRY: &[Registration] = &[Registration::of::<Probe>()];

    fn table(s: &str) -> toml::Table {
        toml::from_str(s).expect("test table")
    }

    /// A registered type is found by role and name, its config typed and its capabilities
    /// asked through the trait; an unknown name lists the known ones of that role only.
    #[test]
    fn a_registration_reads_its_config_and_answers_for_its_type() {
        let spec = parse_config(&[REGISTRY], Role::Stage, "probe", table("n = 4")).unwrap();
        assert_eq!(spec.problems(), vec!["n = 4 must be <= 3".to_string()]);
        assert!(spec.accepts(&Topic::Window) && !spec.accepts(&Topic::Position));
        assert!(spec.emits(&Topic::Score) && !spec.joins());
        let e = parse_config(&[REGISTRY], Role::Stage, "probe", table("m = 1")).unwrap_err();
        assert!(e.contains("unknown field `m`"), "{e}");
        let e = parse_config(&[REGISTRY], Role::Stage, "nope", table("")).unwrap_err();
        assert_eq!(e, r#"unknown stage type "nope" (known: ["probe"])"#);
        let e = parse_config(&[REGISTRY], Role::Sink, "probe", table("")).unwrap_err();
        assert_eq!(e, r#"unknown sink type "probe" (known: [])"#);
    }
}
