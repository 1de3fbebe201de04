//! Start-up and end on a real zenoh mesh (TCP on 127.0.0.1): a producer starts only once its
//! data can reach every consumer, which a consumer's liveliness token alone does not prove; what
//! goes on the wire is the documented JSON under the documented keys and encodings.

use std::collections::BTreeSet;
use std::time::Duration;

use zenoh::Wait;

use touchdown::bus::zenoh::ZenohBus;
use touchdown::bus::{Bus, BusConfig, BusError, Declared, Delivery, Payload, Topic};
use touchdown::core::msg::{Message, Outgoing, Position};

use crate::common::free_port;

fn peer(site: &str, listen: Option<u16>, connect: &[u16]) -> ZenohBus {
    let cfg = BusConfig {
        listen: listen
            .map(|p| format!("tcp/127.0.0.1:{p}"))
            .into_iter()
            .collect(),
        connect: connect
            .iter()
            .map(|p| format!("tcp/127.0.0.1:{p}"))
            .collect(),
        ..BusConfig::default()
    };
    ZenohBus::open(&cfg, site).expect("zenoh session")
}

fn ids(v: &[&str]) -> BTreeSet<String> {
    v.iter().map(|s| s.to_string()).collect()
}

const WAIT: Duration = Duration::from_secs(30);

/// A consumer "sink" on `topic` (queue of `queue`) and a producer session connected to it, past
/// both start-up waits: what each end-to-end test starts from.
struct Linked {
    /// Kept open for the test's length.
    _consumer: ZenohBus,
    producer: ZenohBus,
    rx: flume::Receiver<Delivery>,
    _declared: Vec<Declared>,
}

fn linked(site: &str, topic: &Topic, producer_id: &str, queue: usize) -> Linked {
    linked_with(site, topic, producer_id, queue, |_| {})
}

/// As [`linked`], with `before` run on the consumer's session before the producer's opens (so
/// what it declares is known to the producer from its first put).
fn linked_with(
    site: &str,
    topic: &Topic,
    producer_id: &str,
    queue: usize,
    before: impl FnOnce(&ZenohBus),
) -> Linked {
    let port = free_port();
    let consumer = peer(site, Some(port), &[]);
    before(&consumer);
    let (tx, rx) = flume::bounded(queue);
    let sub = consumer.subscribe(topic, "sink", 0, tx).unwrap();
    let alive = consumer.announce("sink").unwrap();
    let producer = peer(site, None, &[port]);
    let sink = ids(&["sink"]);
    producer.await_alive(&sink, WAIT).unwrap();
    producer
        .await_routes(topic, producer_id, &sink, WAIT)
        .unwrap();
    Linked {
        _consumer: consumer,
        producer,
        rx,
        _declared: vec![sub, alive],
    }
}

fn position() -> Position {
    Position {
        site: "routes1".into(),
        vehicle: "uas1".into(),
        source: "replay".into(),
        frame: "site-enu".into(),
        t_ns: 5,
        recv_ns: 6,
        seq: 0,
        track: 0,
        end_of_track: false,
        x: 1.0,
        y: 2.0,
        z: 3.0,
    }
}

/// The consumer answers the probe from its subscriber, and the probes never reach its queue:
/// the first thing it gets is the data published after the check, then the end of stream. On
/// the wire, seen by a plain zenoh subscriber: the documented key, encoding and JSON.
#[test]
fn a_consumer_answers_probes_and_queues_only_data_and_the_wire_is_the_documented_json() {
    let site = "routes1";
    // An application's plain subscriber on the documented keys (its lane drops toward a full
    // client, so it is declared before the producer's session opens).
    let mut raw = None;
    let l = linked_with(site, &Topic::Position, "replay", 64, |c| {
        raw = Some(
            c.session()
                .declare_subscriber("touchdown/routes1/position/**")
                .wait()
                .unwrap(),
        );
    });
    let raw = raw.unwrap();
    let pos = position();
    let mut out = l.producer.publisher(&Topic::Position).unwrap();
    out.put("uas1", Outgoing::Position(&pos)).unwrap();
    out.end("replay").unwrap();
    match l.rx.recv_timeout(WAIT).unwrap() {
        Delivery::Data {
            vehicle,
            payload: Payload::Json(bytes),
            input,
            ..
        } => {
            assert_eq!((vehicle.as_str(), input), ("uas1", 0));
            assert_eq!(bytes, pos.encode());
        }
        other => panic!("expected the position first, got {other:?}"),
    }
    match l.rx.recv_timeout(WAIT).unwrap() {
        Delivery::End { producer, .. } => assert_eq!(producer, "replay"),
        other => panic!("expected the end of stream, got {other:?}"),
    }
    // The plain subscriber sees the data sample and the end of stream as documented.
    let mut seen = Vec::new();
    while seen.len() < 2 {
        let s = raw.recv_timeout(WAIT).unwrap().expect("a sample in time");
        let enc = s.encoding().to_string();
        if enc.ends_with("touchdown.probe.v1") {
            continue; // a probe that was still in flight
        }
        seen.push((
            s.key_expr().to_string(),
            enc,
            s.payload().to_bytes().into_owned(),
        ));
    }
    assert_eq!(seen[0].0, "touchdown/routes1/position/uas1");
    assert_eq!(seen[0].1, "application/json;touchdown.position.v2");
    assert_eq!(seen[0].2, pos.encode());
    assert_eq!(seen[1].0, "touchdown/routes1/position");
    assert_eq!(seen[1].1, "application/json;touchdown.eos.v1");
    assert_eq!(seen[1].2, br#"{"producer":"replay"}"#.to_vec());
}

/// A consumer that is alive but cannot hear the topic (here: it declares its token and no
/// subscriber) is named in a start-up error once the timeout passes, instead of being
/// published into; a consumer that can hear it is not named.
#[test]
fn an_alive_consumer_the_data_cannot_reach_is_named() {
    let site = "routes2";
    let port = free_port();
    let consumers = peer(site, Some(port), &[]);
    let (tx, _rx) = flume::bounded(64);
    let mut declared = vec![consumers.subscribe(&Topic::Window, "gan", 0, tx).unwrap()];
    for id in ["gan", "deaf"] {
        declared.push(consumers.announce(id).unwrap());
    }
    let producer = peer(site, None, &[port]);
    let both = ids(&["deaf", "gan"]);
    producer.await_alive(&both, WAIT).unwrap();
    // The one that hears answers (with time to spare under load), then both with a short wait.
    producer
        .await_routes(&Topic::Window, "window", &ids(&["gan"]), WAIT)
        .unwrap();
    let err = producer
        .await_routes(&Topic::Window, "window", &both, Duration::from_millis(1500))
        .unwrap_err();
    match &err {
        BusError::NoRoute { topic, missing, .. } => {
            assert_eq!(topic, "window");
            assert_eq!(missing, &vec!["deaf".to_string()]);
        }
        other => panic!("expected NoRoute, got {other}"),
    }
    let text = err.to_string();
    assert!(
        text.contains("deaf") && text.contains("window"),
        "error does not name the consumer and topic: {text}"
    );
    drop(declared);
}

/// The end: a consumer confirms each producer's end of stream on receipt, so the producer's
/// process can close its session knowing nothing was left on the link; one that never gets it
/// is named once the wait is over.
#[test]
fn consumers_confirm_the_end_of_stream_before_the_producer_closes() {
    let site = "routes3";
    // Room for all of it: a full queue would hold the end of stream back (back-pressure).
    let l = linked(site, &Topic::Position, "replay", 256);
    let drain = l
        .producer
        .receipts("replay", ids(&["sink", "gone"]))
        .unwrap();
    let pos = position();
    let mut out = l.producer.publisher(&Topic::Position).unwrap();
    for _ in 0..100 {
        out.put("uas1", Outgoing::Position(&pos)).unwrap();
    }
    out.end("replay").unwrap();
    // "sink" confirms; "gone" never subscribed, so it is named after the wait.
    assert_eq!(drain.wait(Duration::from_secs(3)), vec!["gone"]);
    // The receipt came after the consumer had queued all 100 and the end of stream.
    let got: Vec<_> = l.rx.drain().collect();
    assert_eq!(got.len(), 101);
    assert!(matches!(&got[100], Delivery::End { producer, .. } if producer == "replay"));
}
