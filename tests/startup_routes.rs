//! Start-up on a real zenoh mesh (TCP on 127.0.0.1): a producer starts only once its data can
//! reach every consumer, which a consumer's liveliness token alone does not prove.

mod common;

use std::collections::BTreeSet;
use std::time::Duration;

use common::free_port;
use touchdown::bus::zenoh::{Drain, Output, await_alive, await_routes, open, subscribe};
use touchdown::bus::{BusConfig, BusError, Topic, topic::health_key};
use touchdown::msg::{EndOfStream, Message, Position};

fn peer(listen: Option<u16>, connect: &[u16]) -> BusConfig {
    BusConfig {
        listen: listen
            .map(|p| format!("tcp/127.0.0.1:{p}"))
            .into_iter()
            .collect(),
        connect: connect
            .iter()
            .map(|p| format!("tcp/127.0.0.1:{p}"))
            .collect(),
        ..BusConfig::default()
    }
}

fn ids(v: &[&str]) -> BTreeSet<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// A consumer "sink" on `topic` (queue of `queue`) and a producer session connected to it, past
/// both start-up waits: what each end-to-end test starts from.
struct Linked {
    consumer: zenoh::Session,
    producer: zenoh::Session,
    rx: flume::Receiver<touchdown::bus::zenoh::Delivery>,
    _sub: zenoh::pubsub::Subscriber<()>,
    _token: zenoh::liveliness::LivelinessToken,
}

async fn linked(site: &str, topic: &Topic, producer_id: &str, queue: usize) -> Linked {
    let port = free_port();
    let consumer = open(&peer(Some(port), &[])).await.unwrap();
    let (tx, rx) = flume::bounded(queue);
    let _sub = subscribe(&consumer, site, topic, "sink", 0, tx)
        .await
        .unwrap();
    let _token = consumer
        .liveliness()
        .declare_token(health_key(site, "sink"))
        .await
        .unwrap();
    let producer = open(&peer(None, &[port])).await.unwrap();
    let sink = ids(&["sink"]);
    let wait = Duration::from_secs(30);
    await_alive(&producer, site, &sink, wait).await.unwrap();
    await_routes(&producer, site, topic, producer_id, &sink, wait)
        .await
        .unwrap();
    Linked {
        consumer,
        producer,
        rx,
        _sub,
        _token,
    }
}

/// The consumer answers the probe from its subscriber, and the probes never reach its queue:
/// the first thing it gets is the data published after the check, then the end of stream.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_consumer_answers_probes_and_queues_only_data() {
    let site = "routes1";
    // The subscriber and token are bound (not `..`): dropping them would undeclare them.
    let Linked {
        consumer,
        producer,
        rx,
        _sub,
        _token,
    } = linked(site, &Topic::Position, "replay", 64).await;

    let p = producer.clone();
    tokio::task::spawn_blocking(move || {
        let mut out = Output::new::<Position>(p, site, Topic::Position);
        out.put("uas1", b"{}".to_vec()).unwrap();
        out.end("replay").unwrap();
    })
    .await
    .unwrap();
    let first = rx.recv_timeout(Duration::from_secs(30)).unwrap();
    assert_eq!(first.key, "touchdown/routes1/position/uas1");
    assert_eq!(first.payload, b"{}");
    let second = rx.recv_timeout(Duration::from_secs(30)).unwrap();
    assert_eq!(second.key, "touchdown/routes1/position");
    assert_eq!(
        EndOfStream::decode(&second.payload).unwrap().producer,
        "replay"
    );
    producer.close().await.unwrap();
    consumer.close().await.unwrap();
}

/// A consumer that is alive but cannot hear the topic (here: it declares its token and no
/// subscriber) is named in a start-up error once the timeout passes, instead of being
/// published into; a consumer that can hear it is not named.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_alive_consumer_the_data_cannot_reach_is_named() {
    let site = "routes2";
    let port = free_port();
    let consumers = open(&peer(Some(port), &[])).await.unwrap();
    let (tx, _rx) = flume::bounded(64);
    let _sub = subscribe(&consumers, site, &Topic::Window, "gan", 0, tx)
        .await
        .unwrap();
    let mut tokens = Vec::new();
    for id in ["gan", "deaf"] {
        tokens.push(
            consumers
                .liveliness()
                .declare_token(health_key(site, id))
                .await
                .unwrap(),
        );
    }

    let producer = open(&peer(None, &[port])).await.unwrap();
    let both = ids(&["deaf", "gan"]);
    await_alive(&producer, site, &both, Duration::from_secs(30))
        .await
        .unwrap();
    // The one that hears answers (with time to spare under load), then both with a short wait.
    await_routes(
        &producer,
        site,
        &Topic::Window,
        "window",
        &ids(&["gan"]),
        Duration::from_secs(30),
    )
    .await
    .unwrap();
    let err = await_routes(
        &producer,
        site,
        &Topic::Window,
        "window",
        &both,
        Duration::from_millis(1500),
    )
    .await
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
    producer.close().await.unwrap();
    consumers.close().await.unwrap();
}

/// The end: a consumer confirms each producer's end of stream on receipt, so the producer's
/// process can close its session knowing nothing was left on the link; one that never gets it
/// is named once the wait is over.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn consumers_confirm_the_end_of_stream_before_the_producer_closes() {
    let site = "routes3";
    // Room for all of it: a full queue would hold the end of stream back (back-pressure).
    // The subscriber and token are bound (not `..`): dropping them would undeclare them.
    let Linked {
        consumer,
        producer,
        rx,
        _sub,
        _token,
    } = linked(site, &Topic::Score, "score", 256).await;
    let drain = Drain::declare(&producer, site, "score", ids(&["sink", "gone"]))
        .await
        .unwrap();
    let p = producer.clone();
    tokio::task::spawn_blocking(move || {
        let mut out = Output::new::<Position>(p, site, Topic::Score);
        for _ in 0..100 {
            out.put("uas1", b"{}".to_vec()).unwrap();
        }
        out.end("score").unwrap();
    })
    .await
    .unwrap();
    // "sink" confirms; "gone" never subscribed, so it is named after the wait.
    assert_eq!(drain.wait(Duration::from_secs(3)).await, vec!["gone"]);
    // The receipt came after the consumer had queued all 100 and the end of stream.
    let got: Vec<_> = rx.drain().collect();
    assert_eq!(got.len(), 101);
    assert_eq!(
        EndOfStream::decode(&got[100].payload).unwrap().producer,
        "score"
    );
    producer.close().await.unwrap();
    consumer.close().await.unwrap();
}
