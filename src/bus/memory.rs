//! In-memory backend: every [`MemoryBus`] made from one [`Hub`] is a component's view of the
//! same process-local bus, with the guarantees of the contract ([`super`]) and no encoding: the
//! typed values are handed over as they are, straight into each consumer's queue. The links
//! between components of one `touchdown run` process take it (`in_process.rs`); tests of
//! components and of the contract use it alone.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::{Bus, BusError, Declared, Delivery, Payload, Publish, Receipts, Topic};
use crate::core::msg::{Outgoing, Stats};

struct Subscription {
    id: u64,
    site: String,
    topic: Topic,
    consumer: String,
    input: usize,
    queue: flume::Sender<Delivery>,
}

#[derive(Default)]
struct State {
    next_id: u64,
    subscriptions: Vec<Subscription>,
    /// Liveliness: (site, component) -> how many announcements are live.
    alive: BTreeMap<(String, String), usize>,
    /// (site, producer, consumer) whose end of stream is confirmed.
    receipts: BTreeSet<(String, String, String)>,
    /// The last stats snapshot of each (site, component).
    stats: BTreeMap<(String, String), Stats>,
}

/// One in-process bus, shared by the [`MemoryBus`] handles made from it.
#[derive(Clone, Default)]
pub struct Hub {
    inner: Arc<(Mutex<State>, Condvar)>,
    /// Bumped (under the lock) whenever the subscriptions change, so a publisher re-reads its
    /// queues only then, not under the lock at every message.
    generation: Arc<AtomicU64>,
}

impl Hub {
    pub fn new() -> Self {
        Self::default()
    }

    /// The last stats snapshot each component of `site` published.
    pub fn stats(&self, site: &str) -> Vec<Stats> {
        let st = self.inner.0.lock().unwrap_or_else(|e| e.into_inner());
        st.stats
            .iter()
            .filter(|((s, _), _)| s == site)
            .map(|(_, v)| v.clone())
            .collect()
    }

    /// A handle on the hub for one site (as a zenoh session is one process's).
    pub fn bus(&self, site: &str) -> MemoryBus {
        MemoryBus {
            hub: self.clone(),
            site: site.to_string(),
        }
    }

    fn state(&self) -> MutexGuard<'_, State> {
        // A panic while holding the lock leaves plain data behind: keep using it.
        self.inner.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn changed(&self) {
        self.inner.1.notify_all();
    }

    /// Waits until `done` holds for the state, or `deadline`; returns whether it held.
    fn wait_for(&self, deadline: Instant, mut done: impl FnMut(&State) -> bool) -> bool {
        let mut st = self.state();
        loop {
            if done(&st) {
                return true;
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return false;
            }
            st = match self.inner.1.wait_timeout(st, left) {
                Ok((g, _)) => g,
                Err(e) => e.into_inner().0,
            };
        }
    }

    /// The queues subscribed to `topic` on `site`, cloned out of the lock so that a full queue
    /// blocks only its producer, with the generation of the subscriptions they are from.
    fn queues(&self, site: &str, topic: &Topic) -> (u64, Queues) {
        let st = self.state();
        let queues = st
            .subscriptions
            .iter()
            .filter(|s| s.site == site && s.topic == *topic)
            .map(|s| (s.input, s.consumer.clone(), s.queue.clone()))
            .collect();
        (self.generation.load(Ordering::Acquire), queues)
    }

    /// The subscriptions changed (called with the lock held).
    fn resubscribed(&self) {
        self.generation.fetch_add(1, Ordering::AcqRel);
    }
}

/// A topic's consumers: input index, consumer, its queue.
type Queues = Vec<(usize, String, flume::Sender<Delivery>)>;

/// One site's view of a [`Hub`].
#[derive(Clone)]
pub struct MemoryBus {
    hub: Hub,
    site: String,
}

/// A component on a site: two sites on one hub never meet.
fn on(site: &str, id: &str) -> (String, String) {
    (site.to_string(), id.to_string())
}

struct Unsubscribe {
    hub: Hub,
    id: u64,
}

impl Drop for Unsubscribe {
    fn drop(&mut self) {
        let mut st = self.hub.state();
        st.subscriptions.retain(|s| s.id != self.id);
        self.hub.resubscribed();
        drop(st);
        self.hub.changed();
    }
}

struct Alive {
    hub: Hub,
    id: (String, String),
}

impl Drop for Alive {
    fn drop(&mut self) {
        let mut st = self.hub.state();
        if let Some(n) = st.alive.get_mut(&self.id) {
            *n -= 1;
            if *n == 0 {
                st.alive.remove(&self.id);
            }
        }
        drop(st);
        self.hub.changed();
    }
}

impl Bus for MemoryBus {
    fn name(&self) -> &'static str {
        "memory"
    }

    fn subscribe(
        &self,
        topic: &Topic,
        consumer: &str,
        input: usize,
        queue: flume::Sender<Delivery>,
    ) -> Result<Declared, BusError> {
        let mut st = self.hub.state();
        st.next_id += 1;
        let id = st.next_id;
        st.subscriptions.push(Subscription {
            id,
            site: self.site.clone(),
            topic: topic.clone(),
            consumer: consumer.to_string(),
            input,
            queue,
        });
        self.hub.resubscribed();
        drop(st);
        self.hub.changed();
        Ok(Box::new(Unsubscribe {
            hub: self.hub.clone(),
            id,
        }))
    }

    fn publisher(&self, topic: &Topic) -> Result<Box<dyn Publish>, BusError> {
        Ok(Box::new(MemoryPublisher {
            hub: self.hub.clone(),
            site: self.site.clone(),
            topic: topic.clone(),
            cached: None,
        }))
    }

    fn announce(&self, component: &str) -> Result<Declared, BusError> {
        let id = on(&self.site, component);
        *self.hub.state().alive.entry(id.clone()).or_insert(0) += 1;
        self.hub.changed();
        Ok(Box::new(Alive {
            hub: self.hub.clone(),
            id,
        }))
    }

    fn await_alive(&self, ids: &BTreeSet<String>, timeout: Duration) -> Result<(), BusError> {
        let deadline = Instant::now() + timeout;
        let missing = |st: &State| -> Vec<String> {
            ids.iter()
                .filter(|i| !st.alive.contains_key(&on(&self.site, i)))
                .cloned()
                .collect()
        };
        if self.hub.wait_for(deadline, |st| missing(st).is_empty()) {
            return Ok(());
        }
        Err(BusError::StartupTimeout {
            secs: timeout.as_secs_f64(),
            missing: missing(&self.hub.state()),
        })
    }

    /// In one process a subscription is its route: a consumer answers once it has subscribed.
    fn await_routes(
        &self,
        topic: &Topic,
        _producer: &str,
        consumers: &BTreeSet<String>,
        timeout: Duration,
    ) -> Result<(), BusError> {
        let deadline = Instant::now() + timeout;
        let missing = |st: &State| -> Vec<String> {
            consumers
                .iter()
                .filter(|c| {
                    !st.subscriptions
                        .iter()
                        .any(|s| s.site == self.site && s.topic == *topic && s.consumer == **c)
                })
                .cloned()
                .collect()
        };
        if self.hub.wait_for(deadline, |st| missing(st).is_empty()) {
            return Ok(());
        }
        Err(BusError::NoRoute {
            secs: timeout.as_secs_f64(),
            topic: topic.to_string(),
            missing: missing(&self.hub.state()),
        })
    }

    fn receipts(
        &self,
        producer: &str,
        consumers: BTreeSet<String>,
    ) -> Result<Box<dyn Receipts>, BusError> {
        Ok(Box::new(MemoryReceipts {
            hub: self.hub.clone(),
            site: self.site.clone(),
            producer: producer.to_string(),
            consumers,
        }))
    }

    fn publish_stats(&self, stats: &Stats) -> Result<(), BusError> {
        let mut st = self.hub.inner.0.lock().unwrap_or_else(|e| e.into_inner());
        st.stats
            .insert((self.site.clone(), stats.component.clone()), stats.clone());
        Ok(())
    }

    fn close(&self) {}
}

struct MemoryPublisher {
    hub: Hub,
    site: String,
    topic: Topic,
    /// The topic's queues as of a generation of the subscriptions.
    cached: Option<(u64, Queues)>,
}

impl MemoryPublisher {
    /// The topic's queues now, re-read only when the subscriptions have changed.
    fn queues(&mut self) -> &Queues {
        let now = self.hub.generation.load(Ordering::Acquire);
        if self.cached.as_ref().is_some_and(|(g, _)| *g != now) {
            self.cached = None;
        }
        let (hub, site, topic) = (&self.hub, &self.site, &self.topic);
        &self.cached.get_or_insert_with(|| hub.queues(site, topic)).1
    }
}

impl Publish for MemoryPublisher {
    fn topic(&self) -> &Topic {
        &self.topic
    }

    fn put(&mut self, vehicle: &str, msg: Outgoing<'_>) -> Result<(), BusError> {
        for (input, _, q) in self.queues() {
            // A send fails only once the consumer has stopped reading; nothing to do then.
            let _ = q.send(Delivery::Data {
                input: *input,
                vehicle: vehicle.to_string(),
                payload: Payload::Value(Box::new(msg.to_owned())),
                arrived: std::time::Instant::now(),
            });
        }
        Ok(())
    }

    fn end(&mut self, producer: &str) -> Result<(), BusError> {
        let (_, queues) = self.hub.queues(&self.site, &self.topic);
        for (input, consumer, q) in queues {
            let queued = q
                .send(Delivery::End {
                    input,
                    producer: producer.to_string(),
                })
                .is_ok();
            if queued {
                self.hub.state().receipts.insert((
                    self.site.clone(),
                    producer.to_string(),
                    consumer,
                ));
                self.hub.changed();
            }
        }
        Ok(())
    }
}

struct MemoryReceipts {
    hub: Hub,
    site: String,
    producer: String,
    consumers: BTreeSet<String>,
}

impl Receipts for MemoryReceipts {
    fn wait(self: Box<Self>, timeout: Duration) -> Vec<String> {
        let missing = |st: &State| -> Vec<String> {
            self.consumers
                .iter()
                .filter(|c| {
                    !st.receipts
                        .contains(&(self.site.clone(), self.producer.clone(), (*c).clone()))
                })
                .cloned()
                .collect()
        };
        self.hub
            .wait_for(Instant::now() + timeout, |st| missing(st).is_empty());
        missing(&self.hub.state())
    }
}
