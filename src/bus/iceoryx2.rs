//! iceoryx2 backend: shared memory between processes on one host, with the fixed-layout
//! payloads of [`super::shm_payload`] (no encoding, no copy through a socket).
//!
//! Services (names are hashed by iceoryx2; every process of a site opens the same ones):
//! - `touchdown/<site>/<topic>`: publish-subscribe of the topic's payload with a [`Frame`]
//!   header (data about a vehicle, a producer's probe, a producer's end of stream, in the order
//!   sent), and an event service of the same name that wakes its subscribers;
//! - `touchdown/<site>/ready/<producer>` and `.../done/<producer>`: consumers' answers to a
//!   producer's probes and their receipts of its end of stream (the consumer's id as text);
//! - `touchdown/<site>/health/<component>`: an event service whose listener is the component's
//!   liveliness;
//! - `touchdown/<site>/stats`: stats snapshots as JSON bytes, overwriting when unread.
//!
//! Back-pressure: data services never overwrite (`enable_safe_overflow(false)`) and publishers
//! retry until delivered, so a full subscriber buffer makes the producer wait. A subscription's
//! thread moves samples into its component's queue and stops reading while that queue is full:
//! the wait reaches the producer through the subscriber's buffer.
//! Waking: the subscription thread sleeps in the listener's `timed_wait` (a socket read, no
//! spinning) until a publisher notifies after its send.
//! Stale resources of a process that died (SIGKILL) are removed at start-up through iceoryx2's
//! own dead-node API, and logged.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt::Debug;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

pub use super::shm_config::ShmConfig;
use super::shm_payload::{Frame, PositionShm, PredictionShm, ScoreShm, Shm, Text, WindowShm, kind};
use super::{Bus, BusError, Declared, Delivery, Payload, Publish, Receipts, Topic, topic};
use crate::core::msg::{Message, Outgoing, Stats};

type S = ipc_threadsafe::Service;
type StatsService = publish_subscribe::PortFactory<S, [u8], ()>;

/// What a stale-resource sweep at start-up found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Sweep {
    /// Dead nodes found, as `name (pid)`.
    pub dead: Vec<String>,
    /// Of those, the ones whose resources this sweep removed.
    pub removed: usize,
}

fn err(
    what: &'static str,
    key: &str,
    e: impl std::error::Error + Send + Sync + 'static,
) -> BusError {
    BusError::Declare {
        what,
        key: key.to_string(),
        source: Box::new(e),
    }
}

fn put_err(key: &str, e: impl std::error::Error + Send + Sync + 'static) -> BusError {
    BusError::Put {
        key: key.to_string(),
        source: Box::new(e),
    }
}

/// How long a subscription thread or a wait sleeps at most between checks of its stop flag.
const TICK: Duration = Duration::from_millis(100);
/// How often a producer repeats its probe while consumers have not answered.
const PROBE_EVERY: Duration = Duration::from_millis(50);
/// How often `await_alive` looks for components that are not alive yet.
const ALIVE_EVERY: Duration = Duration::from_millis(20);

/// Opens a service, retrying for a second while another process is creating it.
fn retry<T, E: Debug>(mut open: impl FnMut() -> Result<T, E>) -> Result<T, E> {
    let deadline = Instant::now() + Duration::from_secs(1);
    loop {
        match open() {
            Ok(v) => return Ok(v),
            Err(e) if Instant::now() >= deadline => return Err(e),
            Err(e) => {
                tracing::trace!(error = ?e, "service busy, retrying");
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
}

/// One process's (or one session's) view of a site's shared-memory bus: one iceoryx2 node.
pub struct Iceoryx2Bus {
    node: Arc<Node<S>>,
    site: String,
    cfg: ShmConfig,
    /// One publisher port per topic in this process, shared by its producers and probes.
    ports: Mutex<HashMap<Topic, Arc<dyn Port>>>,
    stats: Mutex<Option<StatsPort>>,
    /// Receipts of ends of stream this process's subscriptions sent, kept until `close`: a
    /// sample lives in its publisher's memory, so a receipt whose publisher is dropped before
    /// the producer has read it is lost (seen: a consumer that ended 13 ms after its producer,
    /// the producer waiting out its 30-s drain for a receipt already sent).
    receipts_sent: Arc<Mutex<Vec<ControlSender>>>,
}

/// How long `close` waits for producers to have read this process's receipts.
const RECEIPT_LINGER: Duration = Duration::from_secs(2);

struct StatsPort {
    publisher: Publisher<S, [u8], ()>,
    key: String,
}

impl Iceoryx2Bus {
    /// Sweeps stale resources of dead processes, then opens this process's node, named `name`
    /// (for logs and iceoryx2's tools).
    pub fn open(cfg: &ShmConfig, site: &str, name: &str) -> Result<Self, BusError> {
        let config = node_config(cfg)?;
        let sweep = sweep(&config)?;
        if !sweep.dead.is_empty() {
            tracing::info!(dead = ?sweep.dead, removed = sweep.removed, "stale iceoryx2 resources of dead processes cleaned");
        }
        let mut short = name.to_string();
        while short.len() > 100 {
            short.pop();
        }
        let node_name = NodeName::new(&short).map_err(|e| err("node name", name, e))?;
        let node = NodeBuilder::new()
            .config(&config)
            .name(&node_name)
            // touchdown handles SIGINT/SIGTERM itself; iceoryx2 would replace its handlers.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<S>()
            .map_err(|e| err("iceoryx2 node", name, e))?;
        Ok(Self {
            node: Arc::new(node),
            site: site.to_string(),
            cfg: cfg.clone(),
            ports: Mutex::new(HashMap::new()),
            stats: Mutex::new(None),
            receipts_sent: Arc::new(Mutex::new(Vec::new())),
        })
    }

    fn service_name(&self, key: &str) -> Result<ServiceName, BusError> {
        ServiceName::new(key).map_err(|e| err("service name", key, e))
    }

    fn data_service<T: Shm>(
        &self,
        topic: &Topic,
    ) -> Result<publish_subscribe::PortFactory<S, T, Frame>, BusError> {
        let key = topic.root(&self.site);
        let name = self.service_name(&key)?;
        let c = &self.cfg;
        retry(|| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<T>()
                .user_header::<Frame>()
                // Never overwrite: a full buffer makes the producer wait.
                .enable_safe_overflow(false)
                .subscriber_max_buffer_size(c.buffer)
                .history_size(0)
                .max_publishers(c.max_publishers)
                .max_subscribers(c.max_subscribers)
                .max_nodes(c.max_nodes)
                .open_or_create()
        })
        .map_err(|e| err("iceoryx2 service", &key, e))
    }

    fn event_service(&self, key: &str, ports: usize) -> Result<event::PortFactory<S>, BusError> {
        let name = self.service_name(key)?;
        retry(|| {
            self.node
                .service_builder(&name)
                .event()
                .max_notifiers(ports)
                .max_listeners(ports)
                .max_nodes(self.cfg.max_nodes)
                .open_or_create()
        })
        .map_err(|e| err("iceoryx2 event service", key, e))
    }

    /// The answer (`ready`) or receipt (`done`) service of a producer.
    fn control_service(
        &self,
        key: &str,
        overwrite: bool,
    ) -> Result<publish_subscribe::PortFactory<S, Text, ()>, BusError> {
        let name = self.service_name(key)?;
        let ports = self.cfg.control_ports();
        retry(|| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<Text>()
                .enable_safe_overflow(overwrite)
                .subscriber_max_buffer_size(ports)
                .history_size(0)
                .max_publishers(ports)
                .max_subscribers(ports)
                .max_nodes(self.cfg.max_nodes)
                .open_or_create()
        })
        .map_err(|e| err("iceoryx2 service", key, e))
    }

    fn control_sender(&self, key: &str, overwrite: bool) -> Result<ControlSender, BusError> {
        let service = self.control_service(key, overwrite)?;
        let publisher = service
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .create()
            .map_err(|e| err("iceoryx2 publisher", key, e))?;
        let notifier = self
            .event_service(key, self.cfg.control_ports())?
            .notifier_builder()
            .create()
            .map_err(|e| err("iceoryx2 notifier", key, e))?;
        Ok(ControlSender {
            publisher,
            notifier,
            key: key.to_string(),
            service,
        })
    }

    fn control_receiver(&self, key: &str, overwrite: bool) -> Result<ControlReceiver, BusError> {
        let service = self.control_service(key, overwrite)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| err("iceoryx2 subscriber", key, e))?;
        let listener = self
            .event_service(key, self.cfg.control_ports())?
            .listener_builder()
            .create()
            .map_err(|e| err("iceoryx2 listener", key, e))?;
        Ok(ControlReceiver {
            subscriber,
            listener,
            key: key.to_string(),
        })
    }

    fn port(&self, topic: &Topic) -> Result<Arc<dyn Port>, BusError> {
        let mut ports = self.ports.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(p) = ports.get(topic) {
            return Ok(p.clone());
        }
        let port: Arc<dyn Port> = match topic {
            Topic::Position => Arc::new(self.data_port::<PositionShm>(topic)?),
            Topic::Window => Arc::new(self.data_port::<WindowShm>(topic)?),
            Topic::Prediction { .. } => Arc::new(self.data_port::<PredictionShm>(topic)?),
            Topic::Score => Arc::new(self.data_port::<ScoreShm>(topic)?),
            // The other kinds (judgements, accuracy, alerts, conflicts) are few and for
            // applications: zenoh carries them. A kind without a layout is refused by name.
            _ => {
                return Err(BusError::NoSharedMemory {
                    topic: topic.to_string(),
                });
            }
        };
        ports.insert(topic.clone(), port.clone());
        Ok(port)
    }

    fn data_port<T: Shm>(&self, topic: &Topic) -> Result<DataPort<T>, BusError> {
        let key = topic.root(&self.site);
        let publisher = self
            .data_service::<T>(topic)?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .create()
            .map_err(|e| err("iceoryx2 publisher", &key, e))?;
        let notifier = self
            .event_service(&key, self.cfg.control_ports())?
            .notifier_builder()
            .create()
            .map_err(|e| err("iceoryx2 notifier", &key, e))?;
        Ok(DataPort {
            publisher,
            notifier,
            key,
        })
    }

    fn subscribe_typed<T: Shm>(
        &self,
        topic: &Topic,
        consumer: &str,
        input: usize,
        queue: flume::Sender<Delivery>,
    ) -> Result<Declared, BusError> {
        let key = topic.root(&self.site);
        let port_name = PortName::new(consumer).map_err(|e| err("port name", consumer, e))?;
        let subscriber = self
            .data_service::<T>(topic)?
            .subscriber_builder()
            .name(&port_name)
            .create()
            .map_err(|e| err("iceoryx2 subscriber", &key, e))?;
        let listener = self
            .event_service(&key, self.cfg.control_ports())?
            .listener_builder()
            .create()
            .map_err(|e| err("iceoryx2 listener", &key, e))?;
        let stop = Arc::new(AtomicBool::new(false));
        let mut sub = Subscription {
            bus: self.handle(),
            key,
            consumer: consumer.to_string(),
            input,
            queue,
            stop: stop.clone(),
            answers: HashMap::new(),
        };
        let thread = std::thread::Builder::new()
            .name(format!("shm-{consumer}-{input}"))
            .spawn(move || sub.run(&subscriber, &listener))
            .map_err(|e| err("subscription thread", consumer, e))?;
        Ok(Box::new(Running {
            stop,
            thread: Some(thread),
        }))
    }

    /// A second handle on the same node (for subscription threads, which open answer services).
    fn handle(&self) -> Iceoryx2Bus {
        Iceoryx2Bus {
            node: self.node.clone(),
            site: self.site.clone(),
            cfg: self.cfg.clone(),
            ports: Mutex::new(HashMap::new()),
            stats: Mutex::new(None),
            receipts_sent: self.receipts_sent.clone(),
        }
    }

    /// The site's stats service (JSON bytes), and its key.
    fn stats_service(&self) -> Result<(String, StatsService), BusError> {
        let key = topic::stats_root(&self.site);
        let name = self.service_name(&key)?;
        let service = retry(|| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<[u8]>()
                // A monitor that cannot keep up loses old snapshots, never slows the pipeline.
                .enable_safe_overflow(true)
                .max_publishers(self.cfg.control_ports())
                .max_subscribers(self.cfg.control_ports())
                .max_nodes(self.cfg.max_nodes)
                .open_or_create()
        })
        .map_err(|e| err("iceoryx2 service", &key, e))?;
        Ok((key, service))
    }

    fn health_key(&self, component: &str) -> String {
        topic::health_key(&self.site, component)
    }

    /// Whether `component` has a live liveliness listener.
    fn is_alive(&self, component: &str) -> Result<bool, BusError> {
        let key = self.health_key(component);
        let name = self.service_name(&key)?;
        match self
            .node
            .service_builder(&name)
            .event()
            .max_notifiers(1)
            .max_listeners(1)
            .max_nodes(self.cfg.max_nodes)
            .open()
        {
            Ok(service) => Ok(service.dynamic_config().number_of_listeners() > 0),
            // Not there yet (or being created).
            Err(e) => {
                tracing::trace!(component, error = ?e, "not alive yet");
                Ok(false)
            }
        }
    }
}

fn node_config(cfg: &ShmConfig) -> Result<Config, BusError> {
    let mut config = Config::default();
    config.global.prefix =
        FileName::new(cfg.prefix.as_bytes()).map_err(|e| err("iceoryx2 prefix", &cfg.prefix, e))?;
    Ok(config)
}

/// Finds nodes of dead processes under `config`'s prefix and removes what they left, through
/// iceoryx2's dead-node API (never by deleting files by hand).
fn sweep(config: &Config) -> Result<Sweep, BusError> {
    let mut out = Sweep::default();
    Node::<S>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            let what = match view.details() {
                Some(d) => format!("{} (pid {})", d.name().as_str(), d.process_id().value()),
                None => format!("{:?}", view.id()),
            };
            match view.try_remove_stale_resources() {
                Ok(()) => {
                    tracing::warn!(node = %what, "removed the stale iceoryx2 resources of a dead process");
                    out.removed += 1;
                }
                Err(e) => {
                    tracing::warn!(node = %what, error = ?e, "a dead process's iceoryx2 resources were not removed here (another process may be removing them)");
                }
            }
            out.dead.push(what);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("iceoryx2 node list", "", e))?;
    Ok(out)
}

/// Sweeps the stale resources of dead processes under `cfg`'s prefix (what `open` does first).
pub fn clean_dead_nodes(cfg: &ShmConfig) -> Result<Sweep, BusError> {
    sweep(&node_config(cfg)?)
}

/// The publishing half of a topic in one process, whatever its payload type.
trait Port: Send + Sync {
    /// Sends a frame; `msg` is `None` for probes and ends of stream.
    fn send(&self, frame: Frame, msg: Option<&Outgoing<'_>>) -> Result<(), BusError>;
}

struct DataPort<T: Shm> {
    publisher: Publisher<S, T, Frame>,
    notifier: Notifier<S>,
    key: String,
}

impl<T: Shm> Port for DataPort<T> {
    fn send(&self, frame: Frame, msg: Option<&Outgoing<'_>>) -> Result<(), BusError> {
        let payload = match msg {
            Some(m) => T::from_outgoing(m).map_err(|e| put_err(&self.key, e))?,
            None => T::blank(),
        };
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| put_err(&self.key, e))?;
        *sample.user_header_mut() = frame;
        // Waits while a subscriber's buffer is full (RetryUntilDelivered).
        sample
            .write_payload(payload)
            .send()
            .map_err(|e| put_err(&self.key, e))?;
        // A subscriber that misses a wake-up still reads at its next tick.
        if let Err(e) = self.notifier.notify() {
            tracing::debug!(key = %self.key, error = ?e, "wake-up not sent");
        }
        Ok(())
    }
}

struct ControlSender {
    publisher: Publisher<S, Text, ()>,
    notifier: Notifier<S>,
    key: String,
    service: publish_subscribe::PortFactory<S, Text, ()>,
}

impl ControlSender {
    fn send(&self, from: &str) -> Result<(), BusError> {
        let text = Text::new("component", from).map_err(|e| put_err(&self.key, e))?;
        self.publisher
            .send_copy(text)
            .map_err(|e| put_err(&self.key, e))?;
        if let Err(e) = self.notifier.notify() {
            tracing::debug!(key = %self.key, error = ?e, "wake-up not sent");
        }
        Ok(())
    }
}

struct ControlReceiver {
    subscriber: Subscriber<S, Text, ()>,
    listener: Listener<S>,
    key: String,
}

impl ControlReceiver {
    /// Removes from `missing` every component heard from until `deadline` or until none is
    /// missing.
    fn collect(&self, missing: &mut BTreeSet<String>, deadline: Instant) {
        loop {
            loop {
                match self.subscriber.receive() {
                    Ok(Some(sample)) => {
                        if let Ok(id) = sample.payload().get("component") {
                            missing.remove(&id);
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        tracing::warn!(key = %self.key, error = ?e, "cannot read answers");
                        break;
                    }
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if missing.is_empty() || left.is_zero() {
                return;
            }
            if let Err(e) = self.listener.timed_wait(|_| {}, left.min(TICK)) {
                tracing::debug!(key = %self.key, error = ?e, "listener wait failed");
            }
        }
    }
}

/// A subscription's thread, until its declaration is dropped.
struct Running {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for Running {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("an iceoryx2 subscription thread panicked");
        }
    }
}

struct Subscription {
    bus: Iceoryx2Bus,
    key: String,
    consumer: String,
    input: usize,
    queue: flume::Sender<Delivery>,
    stop: Arc<AtomicBool>,
    /// Answer and receipt publishers, per producer, made when first needed.
    answers: HashMap<(u8, String), ControlSender>,
}

impl Subscription {
    fn run<T: Shm>(&mut self, subscriber: &Subscriber<S, T, Frame>, listener: &Listener<S>) {
        while !self.stop.load(Ordering::Relaxed) {
            loop {
                let (frame, payload) = match subscriber.receive() {
                    // Copied out at once: a held sample counts against the borrow limit.
                    Ok(Some(sample)) => (*sample.user_header(), *sample.payload()),
                    Ok(None) => break,
                    Err(e) => {
                        tracing::error!(key = %self.key, error = ?e, "cannot receive");
                        break;
                    }
                };
                if !self.handle(frame, &payload) {
                    return;
                }
            }
            // Sleeps until a publisher's wake-up (pending ones return at once) or the tick.
            if let Err(e) = listener.timed_wait(|_| {}, TICK) {
                tracing::debug!(key = %self.key, error = ?e, "listener wait failed");
            }
        }
    }

    /// Handles one frame; `false` once the component has stopped reading or the subscription
    /// is being dropped.
    fn handle<T: Shm>(&mut self, frame: Frame, payload: &T) -> bool {
        // Only probes and ends name their producer: no allocation per data frame.
        let from = || frame.from.get("producer").unwrap_or_default();
        match frame.kind {
            kind::DATA => {
                let vehicle = match frame.vehicle.get("vehicle") {
                    Ok(v) => v,
                    Err(e) => {
                        tracing::warn!(key = %self.key, error = %e, "frame without a vehicle, dropped");
                        return true;
                    }
                };
                let msg = match payload.to_any() {
                    Ok(m) => m,
                    Err(e) => {
                        tracing::warn!(key = %self.key, %vehicle, error = %e, "malformed {} payload, dropped", T::SCHEMA);
                        return true;
                    }
                };
                self.deliver(Delivery::Data {
                    input: self.input,
                    vehicle,
                    payload: Payload::Value(Box::new(msg)),
                    arrived: std::time::Instant::now(),
                })
            }
            kind::PROBE => {
                let from = from();
                let key = topic::ready_root(&self.bus.site, &from);
                // A lost answer is answered again at the producer's next probe.
                if let Err(e) = self.answer(kind::PROBE, &from, &key) {
                    tracing::debug!(key, error = %e, "probe answer not sent");
                }
                true
            }
            kind::END => {
                let from = from();
                let queued = self.deliver(Delivery::End {
                    input: self.input,
                    producer: from.clone(),
                });
                if queued {
                    let key = topic::done_root(&self.bus.site, &from);
                    if let Err(e) = self.answer(kind::END, &from, &key) {
                        tracing::warn!(key, error = %e, "end of stream receipt not sent");
                    }
                }
                queued
            }
            other => {
                tracing::warn!(key = %self.key, kind = other, "unknown frame kind, ignored");
                true
            }
        }
    }

    /// Queues a delivery, waiting while the component's queue is full; `false` if the
    /// component stopped reading or the subscription is being dropped.
    fn deliver(&self, mut d: Delivery) -> bool {
        loop {
            match self.queue.send_timeout(d, TICK) {
                Ok(()) => return true,
                Err(flume::SendTimeoutError::Timeout(back)) => {
                    if self.stop.load(Ordering::Relaxed) {
                        return false;
                    }
                    d = back;
                }
                Err(flume::SendTimeoutError::Disconnected(_)) => return false,
            }
        }
    }

    fn answer(&mut self, what: u8, producer: &str, key: &str) -> Result<(), BusError> {
        if what == kind::END {
            // Once per producer; kept by the bus until it closes (see `receipts_sent`).
            let sender = self.bus.control_sender(key, false)?;
            sender.send(&self.consumer)?;
            self.bus
                .receipts_sent
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(sender);
            return Ok(());
        }
        let slot = (what, producer.to_string());
        if !self.answers.contains_key(&slot) {
            // Answers may be overwritten (the producer probes again); receipts never are.
            let sender = self.bus.control_sender(key, what == kind::PROBE)?;
            self.answers.insert(slot.clone(), sender);
        }
        self.answers[&slot].send(&self.consumer)
    }
}

impl Bus for Iceoryx2Bus {
    fn name(&self) -> &'static str {
        "iceoryx2"
    }

    fn subscribe(
        &self,
        topic: &Topic,
        consumer: &str,
        input: usize,
        queue: flume::Sender<Delivery>,
    ) -> Result<Declared, BusError> {
        match topic {
            Topic::Position => self.subscribe_typed::<PositionShm>(topic, consumer, input, queue),
            Topic::Window => self.subscribe_typed::<WindowShm>(topic, consumer, input, queue),
            Topic::Prediction { .. } => {
                self.subscribe_typed::<PredictionShm>(topic, consumer, input, queue)
            }
            Topic::Score => self.subscribe_typed::<ScoreShm>(topic, consumer, input, queue),
            _ => Err(BusError::NoSharedMemory {
                topic: topic.to_string(),
            }),
        }
    }

    fn publisher(&self, topic: &Topic) -> Result<Box<dyn Publish>, BusError> {
        Ok(Box::new(Output {
            port: self.port(topic)?,
            topic: topic.clone(),
        }))
    }

    fn announce(&self, component: &str) -> Result<Declared, BusError> {
        let key = self.health_key(component);
        let name = self.service_name(&key)?;
        let service = retry(|| {
            self.node
                .service_builder(&name)
                .event()
                .max_notifiers(1)
                .max_listeners(1)
                .max_nodes(self.cfg.max_nodes)
                .open_or_create()
        })
        .map_err(|e| err("iceoryx2 event service", &key, e))?;
        let listener = service
            .listener_builder()
            .create()
            .map_err(|e| err("liveliness listener", &key, e))?;
        Ok(Box::new((service, listener)))
    }

    fn await_alive(&self, ids: &BTreeSet<String>, timeout: Duration) -> Result<(), BusError> {
        let deadline = Instant::now() + timeout;
        let mut missing = ids.clone();
        loop {
            let mut still = BTreeSet::new();
            for id in missing {
                if !self.is_alive(&id)? {
                    still.insert(id);
                }
            }
            missing = still;
            if missing.is_empty() {
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(BusError::StartupTimeout {
                    secs: timeout.as_secs_f64(),
                    missing: missing.into_iter().collect(),
                });
            }
            std::thread::sleep(ALIVE_EVERY.min(deadline.saturating_duration_since(Instant::now())));
        }
    }

    /// Sends `producer`'s probe through this process's publisher of `topic` (the path its data
    /// takes) until every consumer's subscription has answered it.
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
        let key = topic::ready_root(&self.site, producer);
        let answers = self.control_receiver(&key, true)?;
        let port = self.port(topic)?;
        let probe = Frame {
            kind: kind::PROBE,
            from: Text::new("producer", producer).map_err(|e| put_err(&key, e))?,
            ..Frame::default()
        };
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
            port.send(probe, None)?;
            probes += 1;
            answers.collect(&mut missing, (Instant::now() + PROBE_EVERY).min(deadline));
        }
        tracing::info!(%topic, producer, probes, ms = started.elapsed().as_millis() as u64, "every consumer reached over iceoryx2");
        Ok(())
    }

    fn receipts(
        &self,
        producer: &str,
        consumers: BTreeSet<String>,
    ) -> Result<Box<dyn Receipts>, BusError> {
        let key = topic::done_root(&self.site, producer);
        Ok(Box::new(Drain {
            producer: producer.to_string(),
            consumers,
            receiver: self.control_receiver(&key, false)?,
        }))
    }

    fn publish_stats(&self, stats: &Stats) -> Result<(), BusError> {
        let mut slot = self.stats.lock().unwrap_or_else(|e| e.into_inner());
        if slot.is_none() {
            let (key, service) = self.stats_service()?;
            let publisher = service
                .publisher_builder()
                .initial_max_slice_len(4096)
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .create()
                .map_err(|e| err("iceoryx2 publisher", &key, e))?;
            *slot = Some(StatsPort { publisher, key });
        }
        let Some(port) = slot.as_ref() else {
            return Ok(());
        };
        let bytes = stats.encode();
        let sample = port
            .publisher
            .loan_slice_uninit(bytes.len())
            .map_err(|e| put_err(&port.key, e))?;
        sample
            .write_from_slice(&bytes)
            .send()
            .map_err(|e| put_err(&port.key, e))?;
        Ok(())
    }

    /// Shared memory alone reaches no application: only [`super::routed::RoutedBus`], which
    /// the runtime gives a process with local links, has a zenoh face to forward to.
    fn export(&self, topic: &Topic) -> Result<Option<Box<dyn Publish>>, BusError> {
        Err(BusError::NoFace {
            backend: self.name(),
            topic: topic.to_string(),
        })
    }

    fn close(&self) {
        self.ports.lock().unwrap_or_else(|e| e.into_inner()).clear();
        self.stats.lock().unwrap_or_else(|e| e.into_inner()).take();
        // A producer drops its receipt subscriber once it has every receipt (or gave up):
        // until then, or RECEIPT_LINGER, the receipts this process sent stay readable.
        let sent =
            std::mem::take(&mut *self.receipts_sent.lock().unwrap_or_else(|e| e.into_inner()));
        let deadline = Instant::now() + RECEIPT_LINGER;
        for r in &sent {
            while r.service.dynamic_config().number_of_subscribers() > 0 {
                if Instant::now() >= deadline {
                    tracing::debug!(key = %r.key, "producer still reading receipts at close");
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }
}

/// A component's output on one topic: frames through the process's port of the topic.
struct Output {
    port: Arc<dyn Port>,
    topic: Topic,
}

impl Publish for Output {
    fn topic(&self) -> &Topic {
        &self.topic
    }

    fn put(&mut self, vehicle: &str, msg: Outgoing<'_>) -> Result<(), BusError> {
        let frame = Frame {
            kind: kind::DATA,
            vehicle: Text::new("vehicle", vehicle)
                .map_err(|e| put_err(&self.topic.to_string(), e))?,
            ..Frame::default()
        };
        self.port.send(frame, Some(&msg))
    }

    fn end(&mut self, producer: &str) -> Result<(), BusError> {
        let frame = Frame {
            kind: kind::END,
            from: Text::new("producer", producer)
                .map_err(|e| put_err(&self.topic.to_string(), e))?,
            ..Frame::default()
        };
        self.port.send(frame, None)
    }
}

/// Receipts of one producer's end of stream.
struct Drain {
    producer: String,
    consumers: BTreeSet<String>,
    receiver: ControlReceiver,
}

impl Receipts for Drain {
    fn wait(self: Box<Self>, timeout: Duration) -> Vec<String> {
        let mut missing = self.consumers;
        self.receiver
            .collect(&mut missing, Instant::now() + timeout);
        if missing.is_empty() {
            tracing::debug!(producer = %self.producer, "every consumer confirmed the end of stream");
        }
        missing.into_iter().collect()
    }
}

/// Reads a site's stats snapshots from shared memory (for tests and tools).
pub struct StatsReader {
    subscriber: Subscriber<S, [u8], ()>,
    _node: Arc<Node<S>>,
}

impl StatsReader {
    pub fn open(bus: &Iceoryx2Bus) -> Result<Self, BusError> {
        let (key, service) = bus.stats_service()?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| err("iceoryx2 subscriber", &key, e))?;
        Ok(Self {
            subscriber,
            _node: bus.node.clone(),
        })
    }

    /// Every snapshot received so far, by component (the last of each).
    pub fn drain(&self) -> BTreeMap<String, Stats> {
        let mut out = BTreeMap::new();
        while let Ok(Some(sample)) = self.subscriber.receive() {
            match Stats::decode(sample.payload()) {
                Ok(s) => {
                    out.insert(s.component.clone(), s);
                }
                Err(e) => tracing::warn!(error = %e, "malformed stats snapshot"),
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats(received: u64) -> Stats {
        Stats {
            site: "s".into(),
            component: "c".into(),
            type_name: "cv".into(),
            received,
            sent: 0,
            dropped: BTreeMap::new(),
            dropped_by_vehicle: BTreeMap::new(),
            queue: 0,
            queue_capacity: 1,
            running_s: 0.0,
            ended: false,
            at_ns: 0,
            host: None,
            lag_s: 0.0,
        }
    }

    #[test]
    fn stats_never_wait_for_a_reader_and_reach_one_that_reads() {
        let site = format!("stats-{}", std::process::id());
        let bus = Iceoryx2Bus::open(&ShmConfig::default(), &site, "stats-test").unwrap();
        let reader = StatsReader::open(&bus).unwrap();
        // Far more than the reader's buffer, unread: the oldest are overwritten, none waits.
        for i in 0..1000 {
            bus.publish_stats(&stats(i)).unwrap();
        }
        let got = reader.drain();
        assert_eq!(got["c"].received, 999);
        bus.publish_stats(&stats(5000)).unwrap();
        assert_eq!(reader.drain()["c"].received, 5000);
    }

    #[test]
    fn config_limits_are_checked() {
        assert!(ShmConfig::default().problems().is_empty());
        let bad = ShmConfig {
            max_nodes: 0,
            prefix: "a/b".into(),
            ..ShmConfig::default()
        };
        let p = bad.problems();
        assert_eq!(p.len(), 2, "{p:?}");
    }

    #[test]
    fn a_message_of_another_type_is_refused_by_name() {
        let site = format!("types-{}", std::process::id());
        let bus = Iceoryx2Bus::open(&ShmConfig::default(), &site, "types-test").unwrap();
        let mut out = bus.publisher(&Topic::Window).unwrap();
        let score = crate::core::msg::Score {
            site: "s".into(),
            vehicle: "v".into(),
            model: "cv".into(),
            scorer: "d".into(),
            window_seq: 0,
            t_last_ns: 0,
            score: 0.0,
            window_created_ns: 0,
            scored_ns: 0,
        };
        let e = out
            .put("v", Outgoing::Score(&score))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("touchdown.score.v1") && e.contains("touchdown.window.v2"),
            "{e}"
        );
    }
}
