//! A process's bus when its links travel over two transports: iceoryx2 for links local to its
//! host, zenoh for the rest and for everything outside the pipeline (stats, gateways, external
//! clients). Each topic goes over exactly one transport ([`Routes`]), so no consumer hears a
//! message twice.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use super::iceoryx2::Iceoryx2Bus;
use super::zenoh::ZenohBus;
use super::{Bus, BusError, Declared, Delivery, Publish, Receipts, Topic, Transport};
use crate::core::msg::Stats;

/// Which transport each topic takes, and which topics each component reads and writes (to
/// know where a component's liveliness and receipts are to be found).
#[derive(Debug, Clone, Default)]
pub struct Routes {
    pub topics: BTreeMap<Topic, Transport>,
    pub inputs: BTreeMap<String, Vec<Topic>>,
    pub outputs: BTreeMap<String, Topic>,
}

impl Routes {
    pub fn transport(&self, topic: &Topic) -> Transport {
        self.topics.get(topic).copied().unwrap_or_default()
    }

    /// Whether any link goes over shared memory.
    pub fn any_local(&self) -> bool {
        self.topics.values().any(|t| *t == Transport::Iceoryx2)
    }
}

pub struct RoutedBus {
    zenoh: ZenohBus,
    shm: Iceoryx2Bus,
    routes: Routes,
}

impl RoutedBus {
    pub fn new(zenoh: ZenohBus, shm: Iceoryx2Bus, routes: Routes) -> Self {
        Self { zenoh, shm, routes }
    }

    fn by(&self, t: Transport) -> &dyn Bus {
        match t {
            Transport::Zenoh => &self.zenoh,
            Transport::Iceoryx2 => &self.shm,
        }
    }

    fn of(&self, topic: &Topic) -> &dyn Bus {
        self.by(self.routes.transport(topic))
    }

    /// The transports `component` is reached by from this process: those of this process's
    /// topics that it reads; zenoh for a component outside the pipeline (an application a
    /// gateway waits for).
    fn reached_by(&self, component: &str) -> BTreeSet<Transport> {
        let ours: BTreeSet<Transport> = self
            .routes
            .inputs
            .get(component)
            .into_iter()
            .flatten()
            .filter_map(|t| self.routes.topics.get(t).copied())
            .collect();
        if ours.is_empty() {
            BTreeSet::from([Transport::Zenoh])
        } else {
            ours
        }
    }
}

impl Bus for RoutedBus {
    fn name(&self) -> &'static str {
        "zenoh+iceoryx2"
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

    fn publisher(&self, topic: &Topic) -> Result<Box<dyn Publish>, BusError> {
        self.of(topic).publisher(topic)
    }

    fn output(
        &self,
        topic: &Topic,
        producer: &str,
        consumers: &BTreeSet<String>,
    ) -> Result<Box<dyn Publish>, BusError> {
        self.of(topic).output(topic, producer, consumers)
    }

    /// Alive on both: its producers may reach it over either, and monitors watch zenoh.
    fn announce(&self, component: &str) -> Result<Declared, BusError> {
        let z = self.zenoh.announce(component)?;
        let s = self.shm.announce(component)?;
        Ok(Box::new((z, s)))
    }

    fn await_alive(&self, ids: &BTreeSet<String>, timeout: Duration) -> Result<(), BusError> {
        let deadline = Instant::now() + timeout;
        let mut by: BTreeMap<Transport, BTreeSet<String>> = BTreeMap::new();
        for id in ids {
            for t in self.reached_by(id) {
                by.entry(t).or_default().insert(id.clone());
            }
        }
        for (t, ids) in by {
            let left = deadline.saturating_duration_since(Instant::now());
            self.by(t).await_alive(&ids, left)?;
        }
        Ok(())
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
        let t = self
            .routes
            .outputs
            .get(producer)
            .map(|topic| self.routes.transport(topic))
            .unwrap_or_default();
        self.by(t).receipts(producer, consumers)
    }

    /// On zenoh: stats are for monitors (`touchdown watch`), which are zenoh clients.
    fn publish_stats(&self, stats: &Stats) -> Result<(), BusError> {
        self.zenoh.publish_stats(stats)
    }

    fn export(&self, topic: &Topic) -> Result<Option<Box<dyn Publish>>, BusError> {
        match self.routes.transport(topic) {
            Transport::Iceoryx2 => self.zenoh.publisher(topic).map(Some),
            Transport::Zenoh => Ok(None),
        }
    }

    fn export_receipts(
        &self,
        producer: &str,
        consumers: BTreeSet<String>,
    ) -> Result<Box<dyn Receipts>, BusError> {
        self.zenoh.receipts(producer, consumers)
    }

    fn close(&self) {
        self.shm.close();
        self.zenoh.close();
    }
}
