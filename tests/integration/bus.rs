//! The bus contract's conformance suite (`touchdown::bus::conformance`) against every backend:
//! zenoh (two real sessions linked over TCP on 127.0.0.1, as peers and as clients of a real
//! router), iceoryx2, in-memory and a `touchdown run` process's in-process bus (beside real zenoh
//! sessions); and its own negative controls: a backend that loses messages and one that reorders
//! them must fail it. Then what applications see of an in-process link: the documented keys.

use std::collections::BTreeSet;
use std::time::Duration;
use touchdown::bus::conformance::{self, Backend, Lossy, Reordering};
use touchdown::bus::iceoryx2::{Iceoryx2Bus, ShmConfig};
use touchdown::bus::in_process::InProcessBus;
use touchdown::bus::memory::Hub;
use touchdown::bus::{Delivery, Payload, Topic};
use touchdown::core::msg::{HORIZON, Message, Outgoing, Window};
use zenoh::Wait;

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

/// One `touchdown run` process: two components' views of its in-process bus, one hub, each
/// beside a real zenoh session (not linked: nothing of the contract may need zenoh).
struct InProcess;

/// The conformance suite's components: `src` writes the window topic, `sink` reads it.
fn in_process(hub: &Hub, site: &str) -> InProcessBus {
    let zenoh = ZenohBus::open(
        &BusConfig {
            listen: vec![],
            ..BusConfig::default()
        },
        site,
    )
    .expect("zenoh session");
    let outputs = [
        ("src".to_string(), Some(Topic::Window)),
        ("sink".to_string(), None),
    ]
    .into_iter()
    .collect();
    InProcessBus::new(
        zenoh,
        hub.bus(site),
        BTreeSet::from([Topic::Window]),
        outputs,
    )
}

impl Backend for InProcess {
    fn name(&self) -> String {
        "in-process".into()
    }
    fn pair(&self, site: &str) -> (Box<dyn Bus>, Box<dyn Bus>) {
        let hub = Hub::new();
        (
            Box::new(in_process(&hub, site)),
            Box::new(in_process(&hub, site)),
        )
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
fn the_in_process_bus_keeps_the_bus_contract() {
    assert_conforms(&InProcess);
}

fn window(seq: u64) -> Window {
    Window {
        site: "inproc".into(),
        vehicle: "uas1".into(),
        frame: "site-enu".into(),
        dt: 0.1,
        max_gap: 0.5,
        points: [[seq as f64, 1.0, 2.0]; HORIZON],
        t_last_ns: seq as i64,
        seq,
        track: 0,
        created_ns: 0,
    }
}

/// An in-process link hands its consumer the typed value (nothing encoded), and an application
/// connected over TCP still gets every message on the documented key, as the wire JSON with its
/// schema in the encoding, then the end of stream on the topic's root; the pipeline's lane
/// (`@pipe`) stays off zenoh.
#[test]
fn an_in_process_link_is_typed_and_applications_still_get_the_documented_keys() {
    let site = "inproc";
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let zenoh = ZenohBus::open(
        &BusConfig {
            listen: vec![endpoint.clone()],
            ..BusConfig::default()
        },
        site,
    )
    .expect("the process's session");
    let outputs = [
        ("window".to_string(), Some(Topic::Window)),
        ("cv".to_string(), None),
    ]
    .into_iter()
    .collect();
    let bus = InProcessBus::new(
        zenoh,
        Hub::new().bus(site),
        BTreeSet::from([Topic::Window]),
        outputs,
    );
    let app = ZenohBus::open(
        &BusConfig {
            listen: vec![],
            connect: vec![endpoint],
            ..BusConfig::default()
        },
        site,
    )
    .expect("the application's session");
    let documented = app
        .session()
        .declare_subscriber("touchdown/inproc/window/**")
        .wait()
        .unwrap();
    let pipe = app
        .session()
        .declare_subscriber("touchdown/inproc/@pipe/**")
        .wait()
        .unwrap();
    let wait = Duration::from_secs(30);
    let (tx, rx) = flume::bounded(64);
    let _sub = bus.subscribe(&Topic::Window, "cv", 0, tx).unwrap();
    let _alive = bus.announce("cv").unwrap();
    let cv = BTreeSet::from(["cv".to_string()]);
    bus.await_alive(&cv, wait).unwrap();
    bus.await_routes(&Topic::Window, "window", &cv, wait)
        .unwrap();
    let mut out = bus.output(&Topic::Window, "window", &cv).unwrap();
    // The output learns of the application from zenoh's matching status: wait for it by
    // putting until the application has one (those before may not reach it: its lane drops
    // while nobody listens).
    let mut seq = 0;
    let first_seen = loop {
        out.put("uas1", Outgoing::Window(&window(seq))).unwrap();
        seq += 1;
        if let Ok(Some(s)) = documented.recv_timeout(Duration::from_millis(20)) {
            break s;
        }
        assert!(seq < 1500, "the application never got a window");
    };
    for _ in 0..50 {
        out.put("uas1", Outgoing::Window(&window(seq))).unwrap();
        seq += 1;
    }
    out.end("window").unwrap();

    // The consumer in the process: every window, typed, in order, then the end.
    for want in 0..seq {
        match rx.recv_timeout(wait).unwrap() {
            Delivery::Data {
                vehicle,
                payload: Payload::Value(v),
                ..
            } => {
                assert_eq!(vehicle, "uas1");
                let w = Payload::Value(v).decode::<Window>().unwrap();
                assert_eq!(w, window(want));
            }
            other => panic!("expected window {want} as a typed value, got {other:?}"),
        }
    }
    assert!(
        matches!(rx.recv_timeout(wait).unwrap(), Delivery::End { producer, .. } if producer == "window")
    );

    // The application: the documented key, encoding and JSON of every window from the first it
    // saw, then the end of stream on the root.
    let mut samples = vec![first_seen];
    loop {
        let s = documented
            .recv_timeout(wait)
            .unwrap()
            .expect("a sample in time");
        let end = s.key_expr().as_str() == "touchdown/inproc/window";
        samples.push(s);
        if end {
            break;
        }
    }
    let (end, data) = samples.split_last().unwrap();
    assert!(
        end.encoding().to_string().ends_with("touchdown.eos.v1"),
        "{}",
        end.encoding()
    );
    let first = Window::decode(&data[0].payload().to_bytes()).unwrap().seq;
    assert_eq!(
        data.len() as u64,
        seq - first,
        "windows {first}..{seq} on the documented key"
    );
    for (s, want) in data.iter().zip(first..) {
        assert_eq!(s.key_expr().as_str(), "touchdown/inproc/window/uas1");
        assert_eq!(
            s.encoding().to_string(),
            format!("application/json;{}", Window::SCHEMA)
        );
        assert_eq!(
            s.payload().to_bytes().as_ref(),
            window(want).encode().as_slice()
        );
    }
    // Nothing went on the pipeline's lane: it is in the process (zenoh delivers one session's
    // samples to another in order, so they would have come before the end of stream).
    assert!(pipe.try_recv().unwrap().is_none(), "a sample on @pipe");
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
