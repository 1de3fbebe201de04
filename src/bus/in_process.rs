//! A `touchdown run` process's bus: the links between its own components go straight from one
//! component to the next ([`super::memory`]: typed values into the consumer's queue, no
//! encoding, no key-expression matching, one thread wake-up a hop), while zenoh still serves
//! everything outside the pipeline: each output's applications' lane under the documented keys
//! and schemas (encoded only while an application listens), liveliness, stats, gateways.
//!
//! A link is in-process when every producer and every consumer of its topic runs in this
//! process ([`crate::pipeline::Pipeline::in_process_topics`]); the rest travel over zenoh as
//! before. `[bus] in_process = "zenoh"` ([`super::in_process_config`]) sends every link through
//! the zenoh session instead.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use super::memory::MemoryBus;
use super::zenoh::ZenohBus;
use super::{Bus, BusError, Declared, Delivery, Publish, Receipts, Topic};
use crate::core::msg::{Outgoing, Stats};

pub struct InProcessBus {
    zenoh: ZenohBus,
    direct: MemoryBus,
    /// Topics whose every producer and consumer is in this process.
    local: BTreeSet<Topic>,
    /// Each component's output topic, to find where its receipts are.
    outputs: BTreeMap<String, Topic>,
    /// This process's components.
    ours: BTreeSet<String>,
}

impl InProcessBus {
    /// `direct`: the process's hub (one per process: [`super::memory::Hub`]); `local`: the
    /// topics to keep in the process; `outputs`: each of its components and its output.
    pub fn new(
        zenoh: ZenohBus,
        direct: MemoryBus,
        local: BTreeSet<Topic>,
        outputs: BTreeMap<String, Option<Topic>>,
    ) -> Self {
        let ours = outputs.keys().cloned().collect();
        let outputs = outputs
            .into_iter()
            .filter_map(|(c, t)| t.map(|t| (c, t)))
            .collect();
        Self {
            zenoh,
            direct,
            local,
            outputs,
            ours,
        }
    }

    fn of(&self, topic: &Topic) -> &dyn Bus {
        if self.local.contains(topic) {
            &self.direct
        } else {
            &self.zenoh
        }
    }
}

impl Bus for InProcessBus {
    fn name(&self) -> &'static str {
        "in-process+zenoh"
    }

    fn subscribe(
        &self,
        topic: &Topic,
        consumer: &str,
        input: usize,
        queue: flume::Sender<Delivery>,
    ) -> Result<Declared, BusError> {
        self.of(topic).subscribe(topic, consumer, input, queue)
    }

    /// A feed nobody waits for (tools, tests): in the process and, as before, on zenoh.
    fn publisher(&self, topic: &Topic) -> Result<Box<dyn Publish>, BusError> {
        if !self.local.contains(topic) {
            return self.zenoh.publisher(topic);
        }
        Ok(Box::new(Tee {
            direct: self.direct.publisher(topic)?,
            apps: self.zenoh.publisher(topic)?,
        }))
    }

    fn output(
        &self,
        topic: &Topic,
        producer: &str,
        consumers: &BTreeSet<String>,
    ) -> Result<Box<dyn Publish>, BusError> {
        if !self.local.contains(topic) {
            return self.zenoh.output(topic, producer, consumers);
        }
        // The consumer's bounded queue is the back-pressure: a put waits while it is full.
        Ok(Box::new(Tee {
            direct: self.direct.output(topic, producer, consumers)?,
            apps: self.zenoh.app_feed(topic)?,
        }))
    }

    /// Alive on both: in the process for its producers, on zenoh for monitors and other
    /// processes.
    fn announce(&self, component: &str) -> Result<Declared, BusError> {
        let z = self.zenoh.announce(component)?;
        let d = self.direct.announce(component)?;
        Ok(Box::new((z, d)))
    }

    fn await_alive(&self, ids: &BTreeSet<String>, timeout: Duration) -> Result<(), BusError> {
        let deadline = Instant::now() + timeout;
        let (ours, others): (BTreeSet<String>, BTreeSet<String>) =
            ids.iter().cloned().partition(|id| self.ours.contains(id));
        self.direct.await_alive(&ours, timeout)?;
        let left = deadline.saturating_duration_since(Instant::now());
        self.zenoh.await_alive(&others, left)
    }

    fn await_routes(
        &self,
        topic: &Topic,
        producer: &str,
        consumers: &BTreeSet<String>,
        timeout: Duration,
    ) -> Result<(), BusError> {
        self.of(topic)
            .await_routes(topic, producer, consumers, timeout)
    }

    fn receipts(
        &self,
        producer: &str,
        consumers: BTreeSet<String>,
    ) -> Result<Box<dyn Receipts>, BusError> {
        match self.outputs.get(producer) {
            Some(t) if self.local.contains(t) => self.direct.receipts(producer, consumers),
            _ => self.zenoh.receipts(producer, consumers),
        }
    }

    /// On zenoh: stats are for monitors (`touchdown watch`), which are zenoh clients.
    fn publish_stats(&self, stats: &Stats) -> Result<(), BusError> {
        self.zenoh.publish_stats(stats)
    }

    /// An in-process topic's output serves the applications' keys itself.
    fn export(&self, topic: &Topic) -> Result<Option<Box<dyn Publish>>, BusError> {
        if self.local.contains(topic) {
            return Ok(None);
        }
        self.zenoh.export(topic)
    }

    fn export_receipts(
        &self,
        producer: &str,
        consumers: BTreeSet<String>,
    ) -> Result<Box<dyn Receipts>, BusError> {
        self.zenoh.export_receipts(producer, consumers)
    }

    fn close(&self) {
        self.direct.close();
        self.zenoh.close();
    }
}

/// An in-process topic's publisher: each message to the consumers in the process, then to the
/// applications' lane on zenoh.
struct Tee {
    direct: Box<dyn Publish>,
    apps: Box<dyn Publish>,
}

impl Publish for Tee {
    fn topic(&self) -> &Topic {
        self.direct.topic()
    }

    fn put(&mut self, vehicle: &str, msg: Outgoing<'_>) -> Result<(), BusError> {
        self.direct.put(vehicle, msg)?;
        self.apps.put(vehicle, msg)
    }

    fn end(&mut self, producer: &str) -> Result<(), BusError> {
        self.direct.end(producer)?;
        self.apps.end(producer)
    }
}
