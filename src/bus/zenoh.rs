//! zenoh backend: opening the session, publishing, subscribing into a component's queue.

use std::collections::{BTreeSet, HashMap};
use std::time::Duration;

use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Config, Session};

use super::{BusConfig, BusError, Mode, Topic, topic};
use crate::msg::{EndOfStream, Message, Probe};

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

/// Subscribes `topic` for component `consumer` and forwards every sample into `tx`, tagged with
/// `input`. A producer's start-up probe is answered on its ready key instead (see
/// [`await_routes`]) and never reaches the queue. A producer's end of stream is queued and then
/// confirmed on its done key (see [`Drain`]): samples of one producer arrive in order, so
/// everything it sent before is queued too.
///
/// The callback blocks while the queue is full: that is the back-pressure.
pub async fn subscribe(
    session: &Session,
    site: &str,
    topic: &Topic,
    consumer: &str,
    input: usize,
    tx: flume::Sender<Delivery>,
) -> Result<Subscriber<()>, BusError> {
    let key = topic.subscription(site);
    let probe = encoding_of::<Probe>();
    let eos = encoding_of::<EndOfStream>();
    let (answer, site, consumer) = (session.clone(), site.to_string(), consumer.to_string());
    session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            if sample.kind() != SampleKind::Put {
                return;
            }
            if *sample.encoding() == probe {
                match Probe::decode(&sample.payload().to_bytes()) {
                    Ok(p) => {
                        let key = topic::ready_key(&site, &p.probe_from, &consumer);
                        // A lost answer is answered again at the producer's next probe.
                        if let Err(e) = answer.put(key, Vec::<u8>::new()).wait() {
                            tracing::debug!(error = %e, "probe answer not sent");
                        }
                    }
                    Err(e) => tracing::warn!(key = %sample.key_expr(), error = %e, "malformed probe, ignored"),
                }
                return;
            }
            let d = Delivery {
                input,
                key: sample.key_expr().as_str().to_string(),
                payload: sample.payload().to_bytes().into_owned(),
            };
            let end = (*sample.encoding() == eos)
                .then(|| EndOfStream::decode(&d.payload).ok())
                .flatten();
            // A send fails only once the component has stopped reading; nothing to do then.
            let _ = tx.send(d);
            if let Some(end) = end {
                let key = topic::done_key(&site, &end.producer, &consumer);
                if let Err(e) = answer.put(key, Vec::<u8>::new()).wait() {
                    tracing::warn!(error = %e, "end of stream receipt not sent");
                }
            }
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

/// Receipts of one producer's end of stream. Declared before the producer starts, so none is
/// missed; waited on after it has ended and before its process closes the session, because
/// closing drops what is still queued on the links (a slow consumer's tail was lost so).
pub struct Drain {
    producer: String,
    consumers: BTreeSet<String>,
    receipts: Subscriber<FifoChannelHandler<Sample>>,
}

impl Drain {
    pub async fn declare(
        session: &Session,
        site: &str,
        producer: &str,
        consumers: BTreeSet<String>,
    ) -> Result<Self, BusError> {
        let key = topic::done_all(site, producer);
        let receipts = declare_handshake(session, key, "end of stream receipt subscriber").await?;
        Ok(Self {
            producer: producer.to_string(),
            consumers,
            receipts,
        })
    }

    /// Waits until every consumer has confirmed the end of stream, or `timeout`; returns those
    /// that did not (stopped, or gone).
    pub async fn wait(self, timeout: Duration) -> Vec<String> {
        let mut missing = self.consumers;
        let deadline = tokio::time::Instant::now() + timeout;
        while !missing.is_empty() {
            let Ok(Ok(sample)) =
                tokio::time::timeout_at(deadline, self.receipts.recv_async()).await
            else {
                break;
            };
            if let Some(id) = component_of(&sample) {
                missing.remove(id);
            }
        }
        if missing.is_empty() {
            tracing::debug!(producer = %self.producer, "every consumer confirmed the end of stream");
        }
        missing.into_iter().collect()
    }
}

/// A subscriber on `key` into a channel, for the start-up and end handshakes.
async fn declare_handshake(
    session: &Session,
    key: String,
    what: &'static str,
) -> Result<Subscriber<FifoChannelHandler<Sample>>, BusError> {
    session
        .declare_subscriber(key.clone())
        .await
        .map_err(|e| BusError::Declare {
            what,
            key,
            why: e.to_string(),
        })
}

/// The component a handshake sample is from: the last chunk of its key.
fn component_of(sample: &Sample) -> Option<&str> {
    sample.key_expr().as_str().rsplit('/').next()
}

/// How often a producer repeats its probe while consumers have not answered.
const PROBE_EVERY: Duration = Duration::from_millis(50);

/// Publishes `producer`'s probe on `topic`'s root until every component in `consumers` has
/// answered it, or `timeout` passes. An answer means the consumer's subscriber received a sample
/// this session published on the topic: the data route exists, so nothing published after this
/// returns is lost at start-up.
pub async fn await_routes(
    session: &Session,
    site: &str,
    topic: &Topic,
    producer: &str,
    consumers: &BTreeSet<String>,
    timeout: Duration,
) -> Result<(), BusError> {
    if consumers.is_empty() {
        return Ok(());
    }
    let key = topic::ready_all(site, producer);
    let answers = declare_handshake(session, key, "probe answer subscriber").await?;
    let root = topic.root(site);
    let probe = Probe {
        probe_from: producer.to_string(),
    }
    .encode();
    let mut missing = consumers.clone();
    let started = tokio::time::Instant::now();
    let deadline = started + timeout;
    let mut probes = 0u32;
    while !missing.is_empty() {
        if tokio::time::Instant::now() >= deadline {
            return Err(BusError::NoRoute {
                secs: timeout.as_secs_f64(),
                topic: topic.to_string(),
                missing: missing.into_iter().collect(),
            });
        }
        session
            .put(root.clone(), probe.clone())
            .encoding(encoding_of::<Probe>())
            .await
            .map_err(|e| BusError::Put {
                key: root.clone(),
                why: e.to_string(),
            })?;
        probes += 1;
        let next = (tokio::time::Instant::now() + PROBE_EVERY).min(deadline);
        while !missing.is_empty() {
            let Ok(Ok(sample)) = tokio::time::timeout_at(next, answers.recv_async()).await else {
                break;
            };
            if let Some(id) = component_of(&sample) {
                missing.remove(id);
            }
        }
    }
    // More than one probe: a route (there, or back for the answer) was missing at the first, or
    // an answer was slow.
    tracing::info!(%topic, producer, probes, ms = started.elapsed().as_millis() as u64, "every consumer reached");
    Ok(())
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
                if let Some(id) = component_of(&sample) {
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
