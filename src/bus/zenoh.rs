//! zenoh backend: opening the session, publishing, subscribing into a component's queue.

use std::collections::{BTreeSet, HashMap};
use std::time::Duration;

use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::{Config, Session};

use super::{BusConfig, BusError, Mode, Topic, topic};
use crate::msg::{EndOfStream, Message};

/// Opens the process's zenoh session as `cfg` says.
pub async fn open(cfg: &BusConfig) -> Result<Session, BusError> {
    let mut c = Config::default();
    let mode = match cfg.mode {
        Mode::Peer => "\"peer\"",
        Mode::Client => "\"client\"",
    };
    let set = |c: &mut Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| BusError::Open(format!("config {k} = {v}: {e}")))
    };
    set(&mut c, "mode", mode.to_string())?;
    set(&mut c, "listen/endpoints", json_list(&cfg.listen))?;
    set(&mut c, "connect/endpoints", json_list(&cfg.connect))?;
    set(
        &mut c,
        "scouting/multicast/enabled",
        cfg.multicast_scouting.to_string(),
    )?;
    zenoh::open(c)
        .await
        .map_err(|e| BusError::Open(e.to_string()))
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).unwrap_or_else(|_| "[]".into())
}

/// The zenoh encoding of a message type: `application/json;<schema id>`.
pub fn encoding_of<M: Message>() -> Encoding {
    Encoding::APPLICATION_JSON.with_schema(M::SCHEMA)
}

/// One raw sample as it reached a component.
#[derive(Debug, Clone)]
pub struct Delivery {
    /// Index of the component input (in pipeline order) it arrived on.
    pub input: usize,
    pub key: String,
    pub payload: Vec<u8>,
}

/// Subscribes `topic` and forwards every sample into `tx`, tagged with `input`.
///
/// The callback blocks while the queue is full: that is the back-pressure.
pub async fn subscribe(
    session: &Session,
    site: &str,
    topic: &Topic,
    input: usize,
    tx: flume::Sender<Delivery>,
) -> Result<Subscriber<()>, BusError> {
    let key = topic.subscription(site);
    session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            if sample.kind() != SampleKind::Put {
                return;
            }
            let d = Delivery {
                input,
                key: sample.key_expr().as_str().to_string(),
                payload: sample.payload().to_bytes().into_owned(),
            };
            // A send fails only once the component has stopped reading; nothing to do then.
            let _ = tx.send(d);
        })
        .await
        .map_err(|e| BusError::Declare {
            what: "subscriber",
            key,
            why: e.to_string(),
        })
}

/// A component's output: publishes messages of one topic, one key per vehicle.
pub struct Output {
    session: Session,
    site: String,
    topic: Topic,
    encoding: Encoding,
    publishers: HashMap<String, Publisher<'static>>,
}

/// Keep at most this many per-vehicle publishers declared; beyond it, the cache is cleared.
const MAX_PUBLISHERS: usize = 4096;

impl Output {
    pub fn new<M: Message>(session: Session, site: &str, topic: Topic) -> Self {
        Self {
            session,
            site: site.to_string(),
            topic,
            encoding: encoding_of::<M>(),
            publishers: HashMap::new(),
        }
    }

    pub fn topic(&self) -> &Topic {
        &self.topic
    }

    /// Publishes `payload` (already encoded) for `vehicle`, blocking under back-pressure.
    pub fn put(&mut self, vehicle: &str, payload: Vec<u8>) -> Result<(), BusError> {
        if !self.publishers.contains_key(vehicle) {
            if self.publishers.len() >= MAX_PUBLISHERS {
                self.publishers.clear();
            }
            let key = self.topic.key(&self.site, vehicle);
            let p = self
                .session
                .declare_publisher(key.clone())
                .encoding(self.encoding.clone())
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(|e| BusError::Declare {
                    what: "publisher",
                    key,
                    why: e.to_string(),
                })?;
            self.publishers.insert(vehicle.to_string(), p);
        }
        let p = &self.publishers[vehicle];
        p.put(payload).wait().map_err(|e| BusError::Put {
            key: p.key_expr().to_string(),
            why: e.to_string(),
        })
    }

    /// Publishes end of stream for `producer` on the topic's root.
    pub fn end(&self, producer: &str) -> Result<(), BusError> {
        let key = self.topic.root(&self.site);
        let msg = EndOfStream {
            producer: producer.to_string(),
        };
        self.session
            .put(key.clone(), msg.encode())
            .encoding(encoding_of::<EndOfStream>())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| BusError::Put {
                key,
                why: e.to_string(),
            })
    }
}

/// Waits until every component in `ids` has its liveliness token on `site`.
pub async fn await_alive(
    session: &Session,
    site: &str,
    ids: &BTreeSet<String>,
    timeout: Duration,
) -> Result<(), BusError> {
    if ids.is_empty() {
        return Ok(());
    }
    let key = topic::health_all(site);
    let sub = session
        .liveliness()
        .declare_subscriber(key.clone())
        .history(true)
        .await
        .map_err(|e| BusError::Declare {
            what: "liveliness subscriber",
            key,
            why: e.to_string(),
        })?;
    let mut missing = ids.clone();
    let deadline = tokio::time::Instant::now() + timeout;
    while !missing.is_empty() {
        match tokio::time::timeout_at(deadline, sub.recv_async()).await {
            Ok(Ok(sample)) if sample.kind() == SampleKind::Put => {
                if let Some(id) = sample.key_expr().as_str().rsplit('/').next() {
                    missing.remove(id);
                }
            }
            Ok(Ok(_)) => {}
            Ok(Err(_)) | Err(_) => {
                return Err(BusError::StartupTimeout {
                    secs: timeout.as_secs_f64(),
                    missing: missing.into_iter().collect(),
                });
            }
        }
    }
    Ok(())
}
