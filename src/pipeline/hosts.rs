//! Placement: `[hosts.<name>]` sections say which components run on which edge machine and
//! how that machine's processes reach the site's zenoh router.
//!
//! ```toml
//! [hosts.edge]
//! components = ["window", "cv", "gmr", "gan", "score"]
//! router = ["tls/10.0.0.1:7447"]   # connected to in client mode
//! listen = []                      # default: none (clients of a router need none)
//! ```
//!
//! A process of a host (`touchdown run FILE --host edge`, or `touchdown stage ID` of one of its
//! components) is a zenoh client of its router with multicast scouting off: peers that find
//! each other connect directly, around the router's access control. Its identity on the
//! router (certificate and user name, `[bus] certs`) is the host's name.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::bus::{BusConfig, Mode};

/// One `[hosts.<name>]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostConfig {
    /// Ids of the components it runs.
    pub components: Vec<String>,
    /// The router endpoint(s) its processes connect to as zenoh clients.
    #[serde(default)]
    pub router: Vec<String>,
    /// Endpoints its processes listen on.
    #[serde(default)]
    pub listen: Vec<String>,
}

/// Problems of a placement over `components` (ids), each as one message.
pub fn problems(hosts: &BTreeMap<String, HostConfig>, components: &[&str]) -> Vec<String> {
    let mut out = Vec::new();
    let mut placed: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for (name, h) in hosts {
        if let Err(e) = crate::core::msg::validate_id("host", name) {
            out.push(format!("[hosts.{name}]: {e}"));
        }
        if h.router.is_empty() {
            out.push(format!(
                "[hosts.{name}]: no router endpoint (router = [\"tls/<address>:7447\"])"
            ));
        }
        for ep in h.router.iter().chain(&h.listen) {
            if !(ep.starts_with("tcp/") || ep.starts_with("tls/")) {
                out.push(format!(
                    "[hosts.{name}]: endpoint {ep:?}: only tcp/ and tls/ are built in"
                ));
            }
        }
        if h.components.is_empty() {
            out.push(format!("[hosts.{name}]: runs no component"));
        }
        for c in &h.components {
            if !components.contains(&c.as_str()) {
                out.push(format!(
                    "[hosts.{name}]: no component {c:?} in the pipeline"
                ));
            }
            placed.entry(c).or_default().push(name);
        }
    }
    for c in components {
        match placed.get(c).map(Vec::as_slice) {
            None | Some([]) => out.push(format!(
                "component {c:?} is placed on no host (add it to one [hosts.<name>] components)"
            )),
            Some([_]) => {}
            Some(many) => out.push(format!(
                "component {c:?} is placed on several hosts: {many:?}"
            )),
        }
    }
    out
}

/// The host each component runs on.
pub fn host_of(hosts: &BTreeMap<String, HostConfig>) -> BTreeMap<String, String> {
    hosts
        .iter()
        .flat_map(|(name, h)| h.components.iter().map(move |c| (c.clone(), name.clone())))
        .collect()
}

/// The bus of host `name`'s processes: a client of its router (or of `router`, when given),
/// multicast scouting off, identified as the host.
pub fn bus_of(bus: &BusConfig, name: &str, host: &HostConfig, router: &[String]) -> BusConfig {
    let connect = if router.is_empty() {
        host.router.clone()
    } else {
        router.to_vec()
    };
    BusConfig {
        mode: Mode::Client,
        listen: host.listen.clone(),
        connect,
        multicast_scouting: false,
        identity: bus.identity.clone().or_else(|| Some(name.to_string())),
        ..bus.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn host(components: &[&str], router: &[&str]) -> HostConfig {
        HostConfig {
            components: components.iter().map(|s| s.to_string()).collect(),
            router: router.iter().map(|s| s.to_string()).collect(),
            listen: vec![],
        }
    }

    #[test]
    fn every_component_is_placed_once_and_every_host_has_a_router() {
        let mut hosts = BTreeMap::new();
        hosts.insert("a".to_string(), host(&["x", "y"], &["tls/10.0.0.1:7447"]));
        hosts.insert("b".to_string(), host(&["y", "ghost"], &[]));
        let p = problems(&hosts, &["x", "y", "z"]).join("\n");
        assert!(p.contains("[hosts.b]: no router endpoint"), "{p}");
        assert!(p.contains("no component \"ghost\""), "{p}");
        assert!(p.contains("\"y\" is placed on several hosts"), "{p}");
        assert!(p.contains("\"z\" is placed on no host"), "{p}");
        assert!(!p.contains("\"x\""), "{p}");
        let ok = BTreeMap::from([("a".to_string(), host(&["x"], &["tcp/127.0.0.1:1"]))]);
        assert!(problems(&ok, &["x"]).is_empty());
    }

    #[test]
    fn a_host_bus_is_a_client_of_its_router_named_after_the_host() {
        let h = host(&["x"], &["tls/10.0.0.1:7447"]);
        let bus = BusConfig {
            multicast_scouting: true,
            ..BusConfig::default()
        };
        let b = bus_of(&bus, "edge", &h, &[]);
        assert_eq!(b.mode, Mode::Client);
        assert_eq!(b.connect, ["tls/10.0.0.1:7447"]);
        assert!(b.listen.is_empty() && !b.multicast_scouting);
        assert_eq!(b.identity.as_deref(), Some("edge"));
        let b = bus_of(&bus, "edge", &h, &["tls/127.0.0.1:9".to_string()]);
        assert_eq!(b.connect, ["tls/127.0.0.1:9"]);
    }
}
