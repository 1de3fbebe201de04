//! The bus contract's conformance suite (`touchdown::bus::conformance`) against every backend:
//! zenoh (two real sessions linked over TCP on 127.0.0.1, as peers and as clients of a real
//! router), iceoryx2 and in-memory; and its own negative controls: a backend that loses messages
//! and one that reorders them must fail it.

use std::collections::BTreeSet;
use std::time::Duration;
use touchdown::bus::conformance::{self, Backend, Lossy, Reordering};
use touchdown::bus::iceoryx2::{Iceoryx2Bus, ShmConfig};
use touchdown::bus::memory::Hub;

use touchdown::bus::zenoh::{ZenohBus, open_router};
use touchdown::bus::{Bus, BusConfig, BusError, Mode, Publish, Receipts};

use crate::common::free_port;

/// Two zenoh sessions: the consumer's listening on a free port, the producer's connecting to it.
struct Zenoh;

impl Backend for Zenoh {
    fn name(&self) -> String {
        "zenoh".into()
    }
    fn pair(&self, site: &str) -> (Box<dyn Bus>, Box<dyn Bus>) {
        let port = free_port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let consumer = ZenohBus::open(
            &BusConfig {
                listen: vec![endpoint.clone()],
                ..BusConfig::default()
            },
            site,
        )
        .expect("consumer session");
        let producer = ZenohBus::open(
            &BusConfig {
                listen: vec![],
                connect: vec![endpoint],
                ..BusConfig::default()
            },
            site,
        )
        .expect("producer session");
        (Box::new(consumer), Box::new(producer))
    }
}

/// Two zenoh clients of a router in this process (`touchdown router`'s code, on the repo's
/// router file): everything between them crosses the router, over one link each. The router
/// lives as long as the producer's bus.
struct ZenohRouted;

impl Backend for ZenohRouted {
    fn name(&self) -> String {
        "zenoh through a router".into()
    }
    fn pair(&self, site: &str) -> (Box<dyn Bus>, Box<dyn Bus>) {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("ops/zenoh/router.json5");
        let router = open_router(&file, std::slice::from_ref(&endpoint)).expect("router");
        let client = || BusConfig {
            mode: Mode::Client,
            listen: vec![],
            connect: vec![endpoint.clone()],
            ..BusConfig::default()
        };
        let consumer = ZenohBus::open(&client(), site).expect("consumer session");
        let producer = ZenohBus::open(&client(), site).expect("producer session");
        (
            Box::new(consumer),
            Box::new(Routed {
                bus: producer,
                _router: router,
            }),
        )
    }
}

/// A bus that keeps something else alive beside it (the router of [`ZenohRouted`]).
struct Routed {
    bus: ZenohBus,
    _router: zenoh::Session,
}

impl Bus for Routed {
    fn name(&self) -> &'static str {
        "zenoh"
    }
    fn subscribe(
        &self,
        topic: &touchdown::bus::Topic,
        consumer: &str,
        input: usize,
        queue: flume::Sender<touchdown::bus::Delivery>,
    ) -> Result<touchdown::bus::Declared, BusError> {
        self.bus.subscribe(topic, consumer, input, queue)
    }
    fn publisher(&self, topic: &touchdown::bus::Topic) -> Result<Box<dyn Publish>, BusError> {
        self.bus.publisher(topic)
    }
    fn output(
        &self,
        topic: &touchdown::bus::Topic,
        producer: &str,
        consumers: &BTreeSet<String>,
    ) -> Result<Box<dyn Publish>, BusError> {
        self.bus.output(topic, producer, consumers)
    }
    fn announce(&self, component: &str) -> Result<touchdown::bus::Declared, BusError> {
        self.bus.announce(component)
    }
    fn await_alive(&self, ids: &BTreeSet<String>, timeout: Duration) -> Result<(), BusError> {
        self.bus.await_alive(ids, timeout)
    }
    fn await_routes(
        &self,
        topic: &touchdown::bus::Topic,
        producer: &str,
        consumers: &BTreeSet<String>,
        timeout: Duration,
    ) -> Result<(), BusError> {
        self.bus.await_routes(topic, producer, consumers, timeout)
    }
    fn receipts(
        &self,
        producer: &str,
        consumers: BTreeSet<String>,
    ) -> Result<Box<dyn Receipts>, BusError> {
        self.bus.receipts(producer, consumers)
    }
    fn publish_stats(&self, stats: &touchdown::core::msg::Stats) -> Result<(), BusError> {
        self.bus.publish_stats(stats)
    }
    fn close(&self) {
        self.bus.close()
    }
}

/// Two iceoryx2 nodes (two processes' views) on a site of their own: iceoryx2 services are
/// visible to every process on the host, and tests run in parallel. Subscriber buffers of 2
/// (iceoryx2's default), so the back-pressure check makes the publisher wait.
struct Iceoryx2;

impl Backend for Iceoryx2 {
    fn name(&self) -> String {
        "iceoryx2".into()
    }
    fn pair(&self, site: &str) -> (Box<dyn Bus>, Box<dyn Bus>) {
        let site = format!("{site}-{}", std::process::id());
        let cfg = ShmConfig {
            buffer: 2,
            ..ShmConfig::default()
        };
        let consumer = Iceoryx2Bus::open(&cfg, &site, "consumer").expect("consumer node");
        let producer = Iceoryx2Bus::open(&cfg, &site, "producer").expect("producer node");
        (Box::new(consumer), Box::new(producer))
    }
}

struct Memory;

impl Backend for Memory {
    fn name(&self) -> String {
        "memory".into()
    }
    fn pair(&self, site: &str) -> (Box<dyn Bus>, Box<dyn Bus>) {
        let hub = Hub::new();
        (Box::new(hub.bus(site)), Box::new(hub.bus(site)))
    }
}

fn failures(b: &dyn Backend) -> Vec<String> {
    conformance::run(b)
        .into_iter()
        .filter_map(|o| o.result.err().map(|e| format!("{}: {e}", o.check)))
        .collect()
}

fn assert_conforms(b: &dyn Backend) {
    let f = failures(b);
    assert!(
        f.is_empty(),
        "{} breaks the bus contract:\n{}",
        b.name(),
        f.join("\n")
    );
}

#[test]
fn zenoh_keeps_the_bus_contract() {
    assert_conforms(&Zenoh);
}

#[test]
fn zenoh_through_a_router_keeps_the_bus_contract() {
    assert_conforms(&ZenohRouted);
}

#[test]
fn iceoryx2_keeps_the_bus_contract() {
    assert_conforms(&Iceoryx2);
}

#[test]
fn the_suite_fails_a_lossy_iceoryx2() {
    let f = failures(&Lossy(Iceoryx2));
    assert!(
        f.iter()
            .any(|e| e.starts_with("back-pressure without loss")),
        "{f:?}"
    );
}

#[test]
fn memory_keeps_the_bus_contract() {
    assert_conforms(&Memory);
}

#[test]
fn the_suite_fails_a_lossy_backend() {
    let f = failures(&Lossy(Memory));
    assert!(
        f.iter().any(|e| e.starts_with("order per producer")),
        "{f:?}"
    );
    assert!(
        f.iter()
            .any(|e| e.starts_with("back-pressure without loss")),
        "{f:?}"
    );
    assert!(
        f.iter()
            .any(|e| e.starts_with("end of stream after all data")),
        "{f:?}"
    );
}

#[test]
fn the_suite_fails_a_reordering_backend() {
    let f = failures(&Reordering(Memory));
    assert!(
        f.iter()
            .any(|e| e.starts_with("back-pressure without loss")),
        "{f:?}"
    );
}
