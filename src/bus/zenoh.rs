//! zenoh backend: one session per process; JSON with the schema id in each sample's encoding
//! (`application/json;<schema id>`, the documented wire format of `schemas/wire/`).
//!
//! Every message goes out on two lanes ([`super::topic`]): the pipeline's (`@pipe`), reliable
//! with blocking congestion control and credit, which components subscribe to, and the
//! applications' (the documented keys), reliable but, for a component's output, dropped toward
//! a client whose link is full, so that no application can hold the site (a gateway's feed,
//! [`Bus::publisher`], blocks there: it exists to give the applications it waits for
//! everything). The second copy is put only while an application subscribes to the topic. A
//! subscription's callback never
//! blocks zenoh (it runs on the link's receive task, and a client has one link: see
//! [`super::credit`]); a forwarding thread moves deliveries into the component's queue and
//! grants the producers credit as it does, so a slow consumer slows its producers down instead
//! of losing messages, through a router as between peers. Inside one process zenoh delivers to
//! local subscribers directly; between processes it uses TCP (or TLS).

use std::collections::BTreeSet;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::matching::MatchingListener;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Config, Session};

use super::credit::{Credit, Gate, IDLE_FLUSH, Taken};
use super::{
    Bus, BusConfig, BusError, Declared, Delivery, Mode, Payload, Publish, Receipts, Topic,
    schema_of, topic,
};
use crate::core::msg::{EndOfStream, Message, Outgoing, Probe};

/// One process's zenoh session on one site.
pub struct ZenohBus {
    session: Session,
    site: String,
    /// Messages a producer may have outstanding per consumer (`[bus] queue`).
    window: usize,
}

impl ZenohBus {
    /// Opens the process's zenoh session as `cfg` says.
    pub fn open(cfg: &BusConfig, site: &str) -> Result<Self, BusError> {
        let mut c = Config::default();
        let mode = match cfg.mode {
            Mode::Peer => "\"peer\"",
            Mode::Client => "\"client\"",
        };
        let set = |c: &mut Config, k: &str, v: String| {
            c.insert_json5(k, &v).map_err(|reason| BusError::Config {
                key: k.to_string(),
                value: v.clone(),
                reason,
            })
        };
        set(&mut c, "mode", mode.to_string())?;
        set(&mut c, "listen/endpoints", json_list(&cfg.listen))?;
        set(&mut c, "connect/endpoints", json_list(&cfg.connect))?;
        set(
            &mut c,
            "scouting/multicast/enabled",
            cfg.multicast_scouting.to_string(),
        )?;
        if cfg.mode == Mode::Client {
            // A client waits for its router as long as for its consumers (zenoh's default for
            // clients is to fail at once), so processes may start in any order.
            let ms = (cfg.startup_timeout * 1000.0).round() as i64;
            set(&mut c, "connect/timeout_ms", ms.to_string())?;
        }
        if let Some(dir) = &cfg.certs {
            secure(&mut c, dir, cfg.identity.as_deref())?;
        }
        let session = zenoh::open(c)
            .wait()
            .map_err(|reason| BusError::Open { reason })?;
        Ok(Self {
            session,
            site: site.to_string(),
            window: cfg.queue,
        })
    }

    /// The session, for clients of the bus beside touchdown's own (tests, tools).
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The applications' lane of `topic` alone (the documented keys, dropped toward a full
    /// client, put only while an application listens), for a topic whose pipeline lane does
    /// not travel over zenoh: the in-process path (`in_process.rs`) carries it.
    pub fn app_feed(&self, topic: &Topic) -> Result<Box<dyn Publish>, BusError> {
        Ok(Box::new(Output {
            session: self.session.clone(),
            site: self.site.clone(),
            topic: topic.clone(),
            encoding: encoding(schema_of(topic)),
            apps: CongestionControl::Drop,
            listened: Some(Listened::declare(&self.session, topic, &self.site)?),
            pipe: false,
            producer: None,
            gate: None,
            _declared: Vec::new(),
        }))
    }
}

/// TLS against `dir/ca.pem`, mutual when `dir/<identity>.pem` exists, and the user
/// `identity` with the password of `dir/<identity>.password` (zenoh's `transport/link/tls` and
/// `transport/auth/usrpwd`; the files are what `ops/zenoh/make-certs` writes).
fn secure(c: &mut Config, dir: &std::path::Path, identity: Option<&str>) -> Result<(), BusError> {
    let Some(id) = identity else {
        return Err(BusError::NoIdentity {
            certs: dir.to_path_buf(),
        });
    };
    let file = |name: String| dir.join(name);
    let must_exist = |p: &std::path::Path| {
        if p.is_file() {
            Ok(())
        } else {
            Err(BusError::MissingCredential {
                path: p.to_path_buf(),
            })
        }
    };
    let quoted = |p: &std::path::Path| json_string(&p.display().to_string());
    let set = |c: &mut Config, k: &str, v: String| {
        c.insert_json5(k, &v).map_err(|reason| BusError::Config {
            key: k.to_string(),
            value: v.clone(),
            reason,
        })
    };
    let ca = file("ca.pem".into());
    must_exist(&ca)?;
    set(c, "transport/link/tls/root_ca_certificate", quoted(&ca))?;
    let (cert, key) = (file(format!("{id}.pem")), file(format!("{id}.key")));
    if cert.is_file() {
        must_exist(&key)?;
        set(c, "transport/link/tls/enable_mtls", "true".into())?;
        set(c, "transport/link/tls/connect_certificate", quoted(&cert))?;
        set(c, "transport/link/tls/connect_private_key", quoted(&key))?;
    }
    let pw = file(format!("{id}.password"));
    must_exist(&pw)?;
    let password = std::fs::read_to_string(&pw).map_err(|reason| BusError::PasswordFile {
        path: pw.clone(),
        reason,
    })?;
    set(c, "transport/auth/usrpwd/user", json_string(id))?;
    // Not through `set`: its error would print the password.
    c.insert_json5(
        "transport/auth/usrpwd/password",
        &json_string(password.trim()),
    )
    .map_err(|reason| BusError::Password {
        path: pw.clone(),
        reason,
    })?;
    Ok(())
}

fn json_string(s: &str) -> String {
    serde_json::to_string(s).unwrap_or_else(|_| "\"\"".into())
}

/// A zenoh router from a standard zenoh JSON5 config file (what `zenohd -c FILE` loads), in
/// this process: routes between clients as the stock router does. `listen`, if not empty,
/// replaces the file's listen endpoints.
pub fn open_router(config: &std::path::Path, listen: &[String]) -> Result<Session, BusError> {
    let mut c = Config::from_file(config).map_err(|reason| BusError::ConfigFile {
        path: config.to_path_buf(),
        reason,
    })?;
    let set = |c: &mut Config, k: &str, v: String| {
        c.insert_json5(k, &v).map_err(|reason| BusError::Config {
            key: k.to_string(),
            value: v.clone(),
            reason,
        })
    };
    set(&mut c, "mode", "\"router\"".to_string())?;
    if !listen.is_empty() {
        set(&mut c, "listen/endpoints", json_list(listen))?;
    }
    zenoh::open(c)
        .wait()
        .map_err(|reason| BusError::Open { reason })
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).unwrap_or_else(|_| "[]".into())
}

/// The zenoh encoding of a schema: `application/json;<schema id>`.
pub fn encoding(schema: &'static str) -> Encoding {
    Encoding::APPLICATION_JSON.with_schema(schema)
}

/// The zenoh encoding of a message type.
pub fn encoding_of<M: Message>() -> Encoding {
    encoding(M::SCHEMA)
}

/// A subscriber on `key` into a channel, for the start-up and end handshakes.
fn declare_handshake(
    session: &Session,
    key: String,
    what: &'static str,
) -> Result<Subscriber<FifoChannelHandler<Sample>>, BusError> {
    session
        .declare_subscriber(key.clone())
        .wait()
        .map_err(|e| BusError::Declare {
            what,
            key,
            source: e,
        })
}

/// The component a handshake sample is from: the last chunk of its key.
fn component_of(sample: &Sample) -> Option<&str> {
    sample.key_expr().as_str().rsplit('/').next()
}

/// Receives from a handshake channel until `deadline`; `None` on timeout or a closed channel.
fn recv_until(sub: &Subscriber<FifoChannelHandler<Sample>>, deadline: Instant) -> Option<Sample> {
    sub.recv_deadline(deadline).ok().flatten()
}

/// How often a producer repeats its probe while consumers have not answered.
const PROBE_EVERY: Duration = Duration::from_millis(50);

impl Bus for ZenohBus {
    fn name(&self) -> &'static str {
        "zenoh"
    }

    fn subscribe(
        &self,
        topic: &Topic,
        consumer: &str,
        input: usize,
        queue: flume::Sender<Delivery>,
    ) -> Result<Declared, BusError> {
        let key = topic.pipe_subscription(&self.site);
        let probe = encoding_of::<Probe>();
        let eos = encoding_of::<EndOfStream>();
        let (answer, site, consumer_id, topic) = (
            self.session.clone(),
            self.site.clone(),
            consumer.to_string(),
            topic.clone(),
        );
        // Never block zenoh's link task: the callback only decodes and hands over.
        let (handover, pending) = flume::unbounded::<Handed>();
        let forward = Forward {
            session: self.session.clone(),
            site: self.site.clone(),
            consumer: consumer.to_string(),
            taken: Taken::new(rand_instance(), self.window),
        };
        std::thread::Builder::new()
            .name(format!("zenoh-in-{consumer}"))
            .spawn(move || forward.run(pending, queue))
            .map_err(|e| BusError::Declare {
                what: "forwarding thread",
                key: key.clone(),
                source: e.into(),
            })?;
        let sub = self
            .session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                if sample.kind() != SampleKind::Put {
                    return;
                }
                let bytes = sample.payload().to_bytes();
                if *sample.encoding() == probe {
                    match Probe::decode(&bytes) {
                        Ok(p) => {
                            let key = topic::ready_key(&site, &p.probe_from, &consumer_id);
                            // A lost answer is answered again at the producer's next probe.
                            if let Err(e) = answer.put(key, Vec::<u8>::new()).wait() {
                                tracing::debug!(error = %e, "probe answer not sent");
                            }
                        }
                        Err(e) => tracing::warn!(key = %sample.key_expr(), error = %e, "malformed probe, ignored"),
                    }
                    return;
                }
                if let Some(vehicle) = topic.pipe_vehicle_of(&site, sample.key_expr().as_str()) {
                    // Applications' samples carry no producer: they are never counted.
                    let producer = sample.attachment().and_then(|a| numbered(&a.to_bytes()));
                    // A send fails only once the component has stopped reading; nothing to do then.
                    let _ = handover.send(Handed::Data {
                        delivery: Delivery::Data {
                            input,
                            vehicle: vehicle.to_string(),
                            payload: Payload::Json(bytes.into_owned()),
                            arrived: Instant::now(),
                        },
                        producer,
                    });
                    return;
                }
                // The topic's root: an end of stream (samples of one producer arrive in order, so
                // everything it sent before is handed over too).
                match EndOfStream::decode(&bytes) {
                    Ok(end) if *sample.encoding() == eos => {
                        let _ = handover.send(Handed::End {
                            input,
                            producer: end.producer,
                        });
                    }
                    Ok(_) | Err(_) => {
                        tracing::warn!(key = %sample.key_expr(), encoding = %sample.encoding(), "malformed end of stream, ignored");
                    }
                }
            })
            .wait()
            .map_err(|e| BusError::Declare {
                what: "subscriber",
                key,
                source: e,
            })?;
        Ok(Box::new(sub))
    }

    fn output(
        &self,
        topic: &Topic,
        producer: &str,
        consumers: &BTreeSet<String>,
    ) -> Result<Box<dyn Publish>, BusError> {
        let gate = Arc::new(Gate::new(consumers, self.window));
        let mut declared: Vec<Declared> = Vec::new();
        if !consumers.is_empty() {
            let g = gate.clone();
            let key = topic::credit_all(&self.site, producer);
            let credits = self
                .session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    let consumer = component_of(&sample).unwrap_or_default().to_string();
                    match Credit::decode(&sample.payload().to_bytes()) {
                        Some(c) => g.credit(&consumer, c),
                        None => {
                            tracing::warn!(key = %sample.key_expr(), "malformed credit, ignored")
                        }
                    }
                })
                .wait()
                .map_err(|e| BusError::Declare {
                    what: "credit subscriber",
                    key,
                    source: e,
                })?;
            declared.push(Box::new(credits));
            let g = gate.clone();
            let key = topic::health_all(&self.site);
            let alive = self
                .session
                .liveliness()
                .declare_subscriber(key.clone())
                .history(true)
                .callback(move |sample| {
                    if let Some(c) = component_of(&sample) {
                        g.alive(c, sample.kind() == SampleKind::Put);
                    }
                })
                .wait()
                .map_err(|e| BusError::Declare {
                    what: "liveliness subscriber",
                    key,
                    source: e,
                })?;
            declared.push(Box::new(alive));
        }
        Ok(Box::new(Output {
            session: self.session.clone(),
            site: self.site.clone(),
            topic: topic.clone(),
            encoding: encoding(schema_of(topic)),
            apps: CongestionControl::Drop,
            listened: Some(Listened::declare(&self.session, topic, &self.site)?),
            pipe: true,
            producer: Some(producer.to_string()),
            gate: (!consumers.is_empty()).then_some(gate),
            _declared: declared,
        }))
    }

    fn publisher(&self, topic: &Topic) -> Result<Box<dyn Publish>, BusError> {
        Ok(Box::new(Output {
            session: self.session.clone(),
            site: self.site.clone(),
            topic: topic.clone(),
            encoding: encoding(schema_of(topic)),
            apps: CongestionControl::Block,
            // A feed for applications puts for them always: the gateway starts it once the
            // applications it waits for are there, before a matching status may have arrived.
            listened: None,
            pipe: true,
            producer: None,
            gate: None,
            _declared: Vec::new(),
        }))
    }

    fn announce(&self, component: &str) -> Result<Declared, BusError> {
        let key = topic::health_key(&self.site, component);
        let token = self
            .session
            .liveliness()
            .declare_token(key.clone())
            .wait()
            .map_err(|err| BusError::Declare {
                what: "liveliness token",
                key,
                source: err,
            })?;
        Ok(Box::new(token))
    }

    fn await_alive(&self, ids: &BTreeSet<String>, timeout: Duration) -> Result<(), BusError> {
        if ids.is_empty() {
            return Ok(());
        }
        let key = topic::health_all(&self.site);
        let sub = self
            .session
            .liveliness()
            .declare_subscriber(key.clone())
            .history(true)
            .wait()
            .map_err(|e| BusError::Declare {
                what: "liveliness subscriber",
                key,
                source: e,
            })?;
        let mut missing = ids.clone();
        let deadline = Instant::now() + timeout;
        while !missing.is_empty() {
            match recv_until(&sub, deadline) {
                Some(sample) if sample.kind() == SampleKind::Put => {
                    if let Some(id) = component_of(&sample) {
                        missing.remove(id);
                    }
                }
                Some(_) => {}
                None => {
                    return Err(BusError::StartupTimeout {
                        secs: timeout.as_secs_f64(),
                        missing: missing.into_iter().collect(),
                    });
                }
            }
        }
        Ok(())
    }

    /// Publishes `producer`'s probe on `topic`'s root until every consumer has answered it. An
    /// answer means the consumer's subscriber received a sample this session published on the
    /// topic: the data route exists.
    fn await_routes(
        &self,
        topic: &Topic,
        producer: &str,
        consumers: &BTreeSet<String>,
        timeout: Duration,
    ) -> Result<(), BusError> {
        if consumers.is_empty() {
            return Ok(());
        }
        let key = topic::ready_all(&self.site, producer);
        let answers = declare_handshake(&self.session, key, "probe answer subscriber")?;
        let root = topic.pipe_root(&self.site);
        let probe = Probe {
            probe_from: producer.to_string(),
        }
        .encode();
        let mut missing = consumers.clone();
        let started = Instant::now();
        let deadline = started + timeout;
        let mut probes = 0u32;
        while !missing.is_empty() {
            if Instant::now() >= deadline {
                return Err(BusError::NoRoute {
                    secs: timeout.as_secs_f64(),
                    topic: topic.to_string(),
                    missing: missing.into_iter().collect(),
                });
            }
            self.session
                .put(root.clone(), probe.clone())
                .encoding(encoding_of::<Probe>())
                .wait()
                .map_err(|e| BusError::Put {
                    key: root.clone(),
                    source: e,
                })?;
            probes += 1;
            let next = (Instant::now() + PROBE_EVERY).min(deadline);
            while !missing.is_empty() {
                let Some(sample) = recv_until(&answers, next) else {
                    break;
                };
                if let Some(id) = component_of(&sample) {
                    missing.remove(id);
                }
            }
        }
        // More than one probe: a route (there, or back for the answer) was missing at the
        // first, or an answer was slow.
        tracing::info!(%topic, producer, probes, ms = started.elapsed().as_millis() as u64, "every consumer reached");
        Ok(())
    }

    fn receipts(
        &self,
        producer: &str,
        consumers: BTreeSet<String>,
    ) -> Result<Box<dyn Receipts>, BusError> {
        let key = topic::done_all(&self.site, producer);
        let receipts = declare_handshake(&self.session, key, "end of stream receipt subscriber")?;
        Ok(Box::new(Drain {
            producer: producer.to_string(),
            consumers,
            receipts,
        }))
    }

    fn publish_stats(&self, stats: &crate::core::msg::Stats) -> Result<(), BusError> {
        let key = topic::stats_key(&self.site, &stats.component);
        // Drop, not block: a monitor that cannot keep up must never slow the pipeline.
        self.session
            .put(key.clone(), stats.encode())
            .encoding(encoding_of::<crate::core::msg::Stats>())
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| BusError::Put { key, source: e })
    }

    fn close(&self) {
        if let Err(e) = self.session.close().wait() {
            tracing::debug!(error = %e, "closing the zenoh session");
        }
    }
}

/// What a subscription's callback hands to its forwarding thread.
enum Handed {
    Data {
        delivery: Delivery,
        /// The producer and message number in the sample's attachment, granted credit for it.
        producer: Option<(String, u64)>,
    },
    End {
        input: usize,
        producer: String,
    },
}

/// A subscription's forwarding thread: moves deliveries into the component's bounded queue
/// (waiting there: the back-pressure), grants their producers credit, and confirms each end of
/// stream once it is queued.
struct Forward {
    session: Session,
    site: String,
    consumer: String,
    taken: Taken,
}

impl Forward {
    fn grant(&self, producer: &str, credit: Credit) {
        let key = topic::credit_key(&self.site, producer, &self.consumer);
        // Blocking and reliable: a lost credit could leave a producer waiting.
        if let Err(e) = self
            .session
            .put(key, credit.encode())
            .congestion_control(CongestionControl::Block)
            .wait()
        {
            tracing::warn!(error = %e, producer, "credit not sent");
        }
    }

    /// Hands one delivery on; `false` once the component has stopped reading.
    fn handle(&mut self, handed: Handed, queue: &flume::Sender<Delivery>) -> bool {
        match handed {
            Handed::Data { delivery, producer } => {
                if queue.send(delivery).is_err() {
                    return false;
                }
                if let Some((p, n)) = producer
                    && let Some(credit) = self.taken.take(&p, n)
                {
                    self.grant(&p, credit);
                }
            }
            Handed::End { input, producer } => {
                let key = topic::done_key(&self.site, &producer, &self.consumer);
                if queue.send(Delivery::End { input, producer }).is_err() {
                    return false;
                }
                // Blocking, as data: a dropped receipt would hold its producer's process
                // for startup_timeout and then warn of a loss that did not happen.
                if let Err(e) = self
                    .session
                    .put(key, Vec::<u8>::new())
                    .congestion_control(CongestionControl::Block)
                    .wait()
                {
                    tracing::warn!(error = %e, "end of stream receipt not sent");
                }
            }
        }
        true
    }

    fn run(mut self, pending: flume::Receiver<Handed>, queue: flume::Sender<Delivery>) {
        loop {
            // Nothing to tell: sleep until the next delivery (no timer while idle).
            if !self.taken.untold() {
                match pending.recv() {
                    Ok(h) => {
                        if !self.handle(h, &queue) {
                            return;
                        }
                        continue;
                    }
                    Err(_) => return,
                }
            }
            let handed = match pending.recv_timeout(IDLE_FLUSH) {
                Ok(h) => h,
                Err(flume::RecvTimeoutError::Timeout) => {
                    for (p, credit) in self.taken.flush() {
                        self.grant(&p, credit);
                    }
                    continue;
                }
                Err(flume::RecvTimeoutError::Disconnected) => return,
            };
            if !self.handle(handed, &queue) {
                return;
            }
        }
    }
}

/// A new number for each subscription, so its producers tell a restarted consumer's credit
/// from the previous one's.
/// The producer and message number of a pipeline sample's attachment (`<producer> <number>`).
fn numbered(attachment: &[u8]) -> Option<(String, u64)> {
    let text = std::str::from_utf8(attachment).ok()?;
    let (producer, n) = text.rsplit_once(' ')?;
    Some((producer.to_string(), n.parse().ok()?))
}

fn rand_instance() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or_default(),
    );
    h.write_u32(std::process::id());
    h.finish()
}

/// A component's output: publishes messages of one topic, one key per vehicle.
///
/// Nothing is declared per vehicle: each put names its full key. zenoh keeps state for every
/// declared publisher's key (in this session and in the router) that undeclaring does not give
/// back (eclipse-zenoh/zenoh#1518, #2393), and a simulated site makes a new vehicle id for every
/// flight, so per-vehicle publishers grew the router's memory by half again in ten minutes
/// (`touchdown bench soak`). One publisher per topic, on the applications' wildcard, only tells
/// whether any application listens.
struct Output {
    session: Session,
    site: String,
    topic: Topic,
    encoding: Encoding,
    /// Congestion control toward applications: drop for a component's output (no application
    /// may hold the site); block for a feed that exists for applications, such as a gateway's,
    /// which forwards everything to the applications it waits for.
    apps: CongestionControl,
    /// Whether any application subscribes to this topic; `None`: put for applications always.
    listened: Option<Listened>,
    /// Whether it puts on the pipeline's lane (`false`: the applications' lane only).
    pipe: bool,
    /// The producer its samples name (in the attachment), for its consumers' credit.
    producer: Option<String>,
    /// Its consumers' credit; `None` when nobody is waited for.
    gate: Option<Arc<Gate>>,
    _declared: Vec<Declared>,
}

/// Whether any application subscribes to a topic's documented keys, as zenoh's matching status
/// of a publisher on the topic's wildcard says: a client session sends a put with no declared
/// publisher to its router whether or not anyone listens, so the output asks first.
struct Listened {
    matching: Arc<AtomicBool>,
    _listener: MatchingListener<()>,
    _publisher: Publisher<'static>,
}

impl Listened {
    fn declare(session: &Session, topic: &Topic, site: &str) -> Result<Self, BusError> {
        let key = format!("{}/*", topic.root(site));
        let declare_err = |what: &'static str, e: zenoh::Error| BusError::Declare {
            what,
            key: key.clone(),
            source: e,
        };
        let publisher = session
            .declare_publisher(key.clone())
            .wait()
            .map_err(|e| declare_err("publisher", e))?;
        let matching = Arc::new(AtomicBool::new(false));
        let m = matching.clone();
        let listener = publisher
            .matching_listener()
            .callback(move |status| m.store(status.matching(), Ordering::Release))
            .wait()
            .map_err(|e| declare_err("matching listener", e))?;
        // The listener tells changes; the status now may already be "matching".
        let now = publisher
            .matching_status()
            .wait()
            .map_err(|e| declare_err("matching status", e))?;
        matching.fetch_or(now.matching(), Ordering::AcqRel);
        Ok(Self {
            matching,
            _listener: listener,
            _publisher: publisher,
        })
    }
}

impl Output {
    /// Whether an application listens now (always, for a feed that puts for them always).
    fn listened(&self) -> bool {
        self.listened
            .as_ref()
            .is_none_or(|l| l.matching.load(Ordering::Acquire))
    }
}

impl Publish for Output {
    fn topic(&self) -> &Topic {
        &self.topic
    }

    fn put(&mut self, vehicle: &str, msg: Outgoing<'_>) -> Result<(), BusError> {
        if !self.pipe && !self.listened() {
            // Nobody to encode it for.
            return Ok(());
        }
        // One encoding, shared by both puts (ZBytes clones share the buffer).
        let payload = zenoh::bytes::ZBytes::from(msg.encode());
        let failed = |key: String, e: zenoh::Error| BusError::Put { key, source: e };
        if self.pipe {
            let number = match (&self.gate, &self.producer) {
                (Some(gate), Some(producer)) => Some((producer, gate.acquire(producer))),
                _ => None,
            };
            let key = self.topic.pipe_key(&self.site, vehicle);
            let put = self
                .session
                .put(key.as_str(), payload.clone())
                .encoding(self.encoding.clone())
                .congestion_control(CongestionControl::Block);
            let put = match number {
                Some((producer, n)) => put.attachment(format!("{producer} {n}").into_bytes()),
                None => put,
            };
            put.wait().map_err(|e| failed(key, e))?;
        }
        if !self.listened() {
            return Ok(());
        }
        let key = self.topic.key(&self.site, vehicle);
        self.session
            .put(key.as_str(), payload)
            .encoding(self.encoding.clone())
            .congestion_control(self.apps)
            .wait()
            .map_err(|e| failed(key, e))
    }

    /// Publishes end of stream for `producer` on the topic's root.
    fn end(&mut self, producer: &str) -> Result<(), BusError> {
        let msg = EndOfStream {
            producer: producer.to_string(),
        }
        .encode();
        let pipe = self
            .pipe
            .then(|| (self.topic.pipe_root(&self.site), CongestionControl::Block));
        for (key, cc) in pipe
            .into_iter()
            .chain([(self.topic.root(&self.site), self.apps)])
        {
            self.session
                .put(key.clone(), msg.clone())
                .encoding(encoding_of::<EndOfStream>())
                .congestion_control(cc)
                .wait()
                .map_err(|e| BusError::Put { key, source: e })?;
        }
        Ok(())
    }
}

/// Receipts of one producer's end of stream, waited on after it has ended and before its
/// process closes the session, because closing drops what is still queued on the links (a slow
/// consumer's tail was lost so).
struct Drain {
    producer: String,
    consumers: BTreeSet<String>,
    receipts: Subscriber<FifoChannelHandler<Sample>>,
}

impl Receipts for Drain {
    fn wait(self: Box<Self>, timeout: Duration) -> Vec<String> {
        let mut missing = self.consumers;
        let deadline = Instant::now() + timeout;
        while !missing.is_empty() {
            let Some(sample) = recv_until(&self.receipts, deadline) else {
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
