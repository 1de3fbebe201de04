//! A component's view of the bus: its input queue, its output, its stop signal and counters.
//! The same for every backend: the runtime (or a test) wires it to one.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Display;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use tracing::{trace, warn};

use crate::bus::{BusError, Delivery, Payload, Publish, Topic};
use crate::core::msg::{Data, Outgoing};

/// One message addressed to a vehicle, as a component receives it.
#[derive(Debug)]
pub struct Incoming {
    /// Index of the input (in the order of the pipeline file) it came on.
    pub input: usize,
    pub vehicle: String,
    pub payload: Payload,
}

/// Result of waiting with a deadline.
#[derive(Debug)]
pub enum Recv {
    Msg(Incoming),
    Timeout,
    End,
}

/// Counts of what a component did, reported when it ends.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Counters {
    pub received: u64,
    pub sent: u64,
    /// Dropped messages by reason, e.g. `out_of_order`.
    pub dropped: BTreeMap<String, u64>,
    /// The same drops by vehicle, where a source knows it (what `touchdown watch` shows per
    /// vehicle): vehicle → reason → count.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub dropped_by_vehicle: BTreeMap<String, BTreeMap<String, u64>>,
}

struct Input {
    topic: Topic,
    /// Producers of this topic that have not yet ended.
    pending: BTreeSet<String>,
    /// Those that have.
    ended: BTreeSet<String>,
}

pub struct Io {
    id: String,
    site: String,
    rx: flume::Receiver<Delivery>,
    stop: flume::Receiver<()>,
    stopping: bool,
    warned_pending: bool,
    inputs: Vec<Input>,
    output: Option<Box<dyn Publish>>,
    /// Per input, a publisher of the same topic on the zenoh face (a gateway's).
    exports: Vec<Option<Box<dyn Publish>>>,
    /// Shared with the runtime's stats publisher, which reads it every second.
    counters: Arc<Mutex<Counters>>,
    life: Arc<Mutex<Life>>,
}

/// What the stats publisher sees of a component's life: its queue while it runs (never after:
/// a queue kept open would let a producer block forever on a consumer that has ended), when it
/// started and when it ended.
struct Life {
    queue: Option<flume::Receiver<Delivery>>,
    capacity: usize,
    started: Instant,
    ended: Option<Instant>,
    /// How long the message it took last had waited since it reached this process.
    last_wait: std::time::Duration,
}

/// What the stats publisher reads of a running component: its counters and its queue.
#[derive(Clone)]
pub struct Probe {
    counters: Arc<Mutex<Counters>>,
    life: Arc<Mutex<Life>>,
}

impl Probe {
    /// Its counters now.
    pub fn counters(&self) -> Counters {
        lock(&self.counters).clone()
    }
    /// Messages waiting in its queue (0 once it has ended), and the queue's length.
    pub fn queue(&self) -> (usize, usize) {
        let l = self.life.lock().unwrap_or_else(|e| e.into_inner());
        (l.queue.as_ref().map_or(0, |q| q.len()), l.capacity)
    }
    /// How far behind its newest input it is, in seconds: how long the message it took last
    /// had waited in this process (0 while nothing waits).
    pub fn lag(&self) -> f64 {
        let l = self.life.lock().unwrap_or_else(|e| e.into_inner());
        match &l.queue {
            Some(q) if !q.is_empty() => l.last_wait.as_secs_f64(),
            _ => 0.0,
        }
    }
    /// Seconds it has run (until it ended), and whether it has.
    pub fn running(&self) -> (f64, bool) {
        let l = self.life.lock().unwrap_or_else(|e| e.into_inner());
        let until = l.ended.unwrap_or_else(Instant::now);
        (
            until.duration_since(l.started).as_secs_f64(),
            l.ended.is_some(),
        )
    }
}

/// The counters, even if a component panicked while holding them (they are plain numbers).
fn lock(c: &Mutex<Counters>) -> MutexGuard<'_, Counters> {
    c.lock().unwrap_or_else(|e| e.into_inner())
}

impl Io {
    /// A component's view: its queue `rx` (fed by its subscriptions), a stop channel (dropping
    /// its sender is the stop), each input's topic with the producers expected on it, and the
    /// output.
    pub fn new(
        id: &str,
        site: &str,
        rx: flume::Receiver<Delivery>,
        stop: flume::Receiver<()>,
        inputs: Vec<(Topic, BTreeSet<String>)>,
        output: Option<Box<dyn Publish>>,
    ) -> Self {
        let life = Life {
            capacity: rx.capacity().unwrap_or(0),
            queue: Some(rx.clone()),
            started: Instant::now(),
            ended: None,
            last_wait: std::time::Duration::ZERO,
        };
        Self {
            id: id.to_string(),
            site: site.to_string(),
            rx,
            stop,
            stopping: false,
            warned_pending: false,
            inputs: inputs
                .into_iter()
                .map(|(topic, pending)| Input {
                    topic,
                    pending,
                    ended: BTreeSet::new(),
                })
                .collect(),
            output,
            exports: Vec::new(),
            counters: Arc::new(Mutex::new(Counters::default())),
            life: Arc::new(Mutex::new(life)),
        }
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    pub fn site(&self) -> &str {
        &self.site
    }

    pub fn input_topic(&self, input: usize) -> Option<&Topic> {
        self.inputs.get(input).map(|i| &i.topic)
    }

    /// Has a stop been requested (SIGTERM, or the run is ending)?
    pub fn stop_requested(&mut self) -> bool {
        if !self.stopping && matches!(self.stop.try_recv(), Err(flume::TryRecvError::Disconnected))
        {
            self.stopping = true;
        }
        self.stopping
    }

    /// Sleeps until `deadline`; `false` if a stop came first.
    pub fn sleep_until(&mut self, deadline: Instant) -> bool {
        if self.stop_requested() {
            return false;
        }
        match self.stop.recv_deadline(deadline) {
            Err(flume::RecvTimeoutError::Timeout) => true,
            _ => {
                self.stopping = true;
                false
            }
        }
    }

    /// Next message; `None` once every input has ended, or after a stop once the queue is drained.
    pub fn recv(&mut self) -> Option<Incoming> {
        loop {
            match self.recv_deadline(None) {
                Recv::Msg(m) => return Some(m),
                Recv::End => return None,
                Recv::Timeout => {}
            }
        }
    }

    /// Like [`Io::recv`], but gives up at `deadline`.
    pub fn recv_until(&mut self, deadline: Instant) -> Recv {
        self.recv_deadline(Some(deadline))
    }

    fn all_ended(&self) -> bool {
        self.inputs.iter().all(|i| i.pending.is_empty())
    }

    fn recv_deadline(&mut self, deadline: Option<Instant>) -> Recv {
        loop {
            if self.all_ended() {
                return Recv::End;
            }
            let got = if self.stop_requested() {
                // Stopping: hand over what is already queued (accepted data is never lost), then end.
                match self.rx.try_recv() {
                    Ok(d) => Some(d),
                    Err(_) => {
                        self.warn_pending();
                        return Recv::End;
                    }
                }
            } else if let Ok(d) = self.rx.try_recv() {
                // Something is queued: take it without a selector (flume seeds each new
                // selector from getrandom, a system call per message under load).
                Some(d)
            } else {
                enum Ev {
                    Data(Option<Delivery>),
                    Stop,
                }
                let sel = flume::Selector::new()
                    .recv(&self.rx, |r| Ev::Data(r.ok()))
                    .recv(&self.stop, |_| Ev::Stop);
                let ev = match deadline {
                    Some(d) => match sel.wait_deadline(d) {
                        Ok(ev) => ev,
                        Err(_) => return Recv::Timeout,
                    },
                    None => sel.wait(),
                };
                match ev {
                    Ev::Data(d) => d,
                    Ev::Stop => {
                        self.stopping = true;
                        continue;
                    }
                }
            };
            let Some(d) = got else { return Recv::End };
            if let Some(m) = self.accept(d) {
                return Recv::Msg(m);
            }
        }
    }

    /// Ending on a stop with inputs still open: names the producers whose end of stream never
    /// came, once (what an operator needs when a stage had to be stopped by hand).
    fn warn_pending(&mut self) {
        if self.warned_pending || self.all_ended() {
            return;
        }
        self.warned_pending = true;
        for i in &self.inputs {
            if !i.pending.is_empty() {
                warn!(topic = %i.topic, producers = ?i.pending, received = lock(&self.counters).received, "stopped before end of stream from");
            }
        }
    }

    /// Sorts a delivery into data (returned) or end of stream (recorded).
    fn accept(&mut self, d: Delivery) -> Option<Incoming> {
        match d {
            Delivery::Data {
                input,
                vehicle,
                payload,
                arrived,
            } => {
                self.inputs.get(input)?;
                lock(&self.counters).received += 1;
                self.life
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .last_wait = arrived.elapsed();
                trace!(input, %vehicle, "received");
                Some(Incoming {
                    input,
                    vehicle,
                    payload,
                })
            }
            Delivery::End { input, producer } => {
                let input = self.inputs.get_mut(input)?;
                if input.pending.remove(&producer) {
                    tracing::debug!(topic = %input.topic, %producer, "end of stream");
                    input.ended.insert(producer);
                } else {
                    warn!(topic = %input.topic, %producer, "end of stream from an unexpected producer, ignored")
                }
                None
            }
        }
    }

    /// Publishes `msg` about `vehicle` on this component's output.
    pub fn publish<M: Data>(&mut self, vehicle: &str, msg: &M) -> Result<(), BusError> {
        if let Some(out) = self.output.as_mut() {
            out.put(vehicle, msg.outgoing())?;
            lock(&self.counters).sent += 1;
        }
        Ok(())
    }

    /// Gives inputs publishers of their topics on the zenoh face (`None`: not forwarded).
    pub fn set_exports(&mut self, exports: Vec<Option<Box<dyn Publish>>>) {
        self.exports = exports;
    }

    /// Whether input `input` is forwarded.
    pub fn exports(&self, input: usize) -> bool {
        matches!(self.exports.get(input), Some(Some(_)))
    }

    /// Forwards `msg`, received on `input`, onto the input's zenoh face; `false` if the input
    /// is not forwarded.
    pub fn export(
        &mut self,
        input: usize,
        vehicle: &str,
        msg: Outgoing<'_>,
    ) -> Result<bool, BusError> {
        let Some(Some(out)) = self.exports.get_mut(input) else {
            return Ok(false);
        };
        out.put(vehicle, msg)?;
        lock(&self.counters).sent += 1;
        Ok(true)
    }

    /// Decodes a payload; one that does not decode is counted and logged as `malformed`.
    pub fn decode<M: Data>(&mut self, payload: Payload) -> Option<M> {
        match payload.decode::<M>() {
            Ok(m) => Some(m),
            Err(e) => {
                self.drop_msg("malformed", e);
                None
            }
        }
    }

    /// Counts and logs a dropped message. Logs the first few of each reason, then every 1000th.
    pub fn drop_msg(&mut self, reason: &str, detail: impl Display) {
        let n = {
            let mut c = lock(&self.counters);
            let n = c.dropped.entry(reason.to_string()).or_insert(0);
            *n += 1;
            *n
        };
        if n <= 5 || n.is_multiple_of(1000) {
            warn!(reason, count = n, "dropped: {detail}");
        }
    }

    /// Counts and logs a dropped message about a known vehicle (also counted per vehicle).
    pub fn drop_vehicle(&mut self, vehicle: &str, reason: &str, detail: impl Display) {
        *lock(&self.counters)
            .dropped_by_vehicle
            .entry(vehicle.to_string())
            .or_default()
            .entry(reason.to_string())
            .or_insert(0) += 1;
        self.drop_msg(reason, detail);
    }

    /// Adds `n` drops of `reason` counted before the component started (e.g. while loading a file).
    pub fn add_drops(&mut self, reason: &str, n: u64) {
        if n > 0 {
            *lock(&self.counters)
                .dropped
                .entry(reason.to_string())
                .or_insert(0) += n;
        }
    }

    /// Its counters now.
    pub fn counters(&self) -> Counters {
        lock(&self.counters).clone()
    }

    /// A handle the stats publisher reads while the component runs.
    pub fn probe(&self) -> Probe {
        Probe {
            counters: self.counters.clone(),
            life: self.life.clone(),
        }
    }

    /// The component has ended: its queue is no longer held for the stats publisher.
    fn ended(&self) {
        let mut l = self.life.lock().unwrap_or_else(|e| e.into_inner());
        l.queue = None;
        l.ended.get_or_insert_with(Instant::now);
    }

    /// Publishes end of stream on the output. Called by the runtime when `run` returns.
    pub fn finish(&mut self) -> Result<(), BusError> {
        self.ended();
        // A forwarded topic ends on zenoh as it ended here: each producer that ended, by name.
        for (input, out) in self.inputs.iter().zip(self.exports.iter_mut()) {
            if let Some(out) = out {
                for producer in &input.ended {
                    out.end(producer)?;
                }
            }
        }
        match &mut self.output {
            Some(out) => out.end(&self.id),
            None => Ok(()),
        }
    }
}

impl Drop for Io {
    fn drop(&mut self) {
        self.ended();
    }
}
