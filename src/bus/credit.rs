//! Credit-based flow control between processes: how back-pressure crosses a zenoh router
//! without blocking zenoh's link tasks.
//!
//! A zenoh subscriber callback runs on the link's receive task. If it blocks while its
//! component's queue is full, a client (one link, to its router) hears nothing else any more:
//! no liveliness tokens, no probe answers, no receipts; and the router closes a link it cannot
//! write to for 5 s. So callbacks never block; each subscription hands its deliveries to a
//! forwarding thread, and the wait moves to the producer:
//! - the producer numbers its messages (1, 2, …, in each sample's attachment, beside its name);
//! - the consumer notes the number of each producer's latest message as it enters its
//!   component's queue and publishes it every [`ack_every`] messages on `credit/<producer>/<consumer>`,
//!   and whatever it has not told yet once nothing has arrived for [`IDLE_FLUSH`] (so a
//!   producer whose window is smaller than the consumer's interval, another `bus.queue`, is
//!   never left waiting);
//! - the producer keeps, per expected consumer, how many it sent and how many were counted, and
//!   waits before a put while any live consumer has a full window ([`Gate::window`]) outstanding.
//!
//! So at most one window per producer and consumer is ever in flight or in a forwarding thread,
//! and a slow consumer slows its producers down, as with blocking callbacks. A consumer that
//! disappears (its liveliness token is gone: killed, or cut off with its router) is not waited
//! for until it is back, and what was sent meanwhile is not waited for after. Credit is a
//! message number, not a count of what arrived, so messages lost on the way do not stay
//! outstanding: the next credit names the last message the consumer got (after a restart too,
//! with a new `instance`).

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// One consumer's credit message: its instance (new at each subscription) and the number of
/// the producer's latest message it has taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Credit {
    pub instance: u64,
    pub taken: u64,
}

impl Credit {
    /// Wire form: `<instance> <taken>` in ASCII (an internal key, never read by applications).
    pub fn encode(&self) -> Vec<u8> {
        format!("{} {}", self.instance, self.taken).into_bytes()
    }

    pub fn decode(bytes: &[u8]) -> Option<Self> {
        let text = std::str::from_utf8(bytes).ok()?;
        let (instance, taken) = text.split_once(' ')?;
        Some(Self {
            instance: instance.parse().ok()?,
            taken: taken.parse().ok()?,
        })
    }
}

/// A consumer with nothing new to forward for this long tells its producers what it has taken.
pub const IDLE_FLUSH: Duration = Duration::from_millis(20);

/// How often a consumer grants credit, for a window of `window` messages: four times a window
/// and at least every 16 messages, so a producer that keeps up never waits, even one whose
/// window (its process's `bus.queue`) is smaller than this consumer's.
pub fn ack_every(window: usize) -> u64 {
    (window as u64 / 4).clamp(1, 16)
}

#[derive(Debug, Default)]
struct Link {
    /// The consumer's instance whose count `taken` is, once it has sent one.
    instance: Option<u64>,
    sent: u64,
    taken: u64,
    alive: bool,
}

impl Link {
    fn outstanding(&self) -> u64 {
        self.sent.saturating_sub(self.taken)
    }
}

/// A producer's view of its consumers' credit.
#[derive(Debug)]
pub struct Gate {
    window: u64,
    /// The number of the last message sent (each consumer's `sent` too).
    numbered: std::sync::atomic::AtomicU64,
    links: Mutex<BTreeMap<String, Link>>,
    changed: Condvar,
}

/// How long a producer waits for credit before it logs whom it waits for (and waits on).
const WARN_EVERY: Duration = Duration::from_secs(5);

impl Gate {
    /// A gate over `consumers`, each allowed `window` messages outstanding.
    pub fn new(consumers: &BTreeSet<String>, window: usize) -> Self {
        let links = consumers
            .iter()
            .map(|c| {
                (
                    c.clone(),
                    Link {
                        alive: true,
                        ..Link::default()
                    },
                )
            })
            .collect();
        Self {
            window: window.max(1) as u64,
            numbered: std::sync::atomic::AtomicU64::new(0),
            links: Mutex::new(links),
            changed: Condvar::new(),
        }
    }

    pub fn window(&self) -> u64 {
        self.window
    }

    fn lock(&self) -> MutexGuard<'_, BTreeMap<String, Link>> {
        // A panic elsewhere cannot leave the counters half-updated: every update is one field.
        self.links.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Live consumers whose window is full.
    fn full(links: &BTreeMap<String, Link>, window: u64) -> Vec<String> {
        links
            .iter()
            .filter(|(_, l)| l.alive && l.outstanding() >= window)
            .map(|(c, _)| c.clone())
            .collect()
    }

    /// Waits until every live consumer has room for one more message, then counts it as sent
    /// to each; returns its number. `producer` names the wait in the log.
    pub fn acquire(&self, producer: &str) -> u64 {
        let mut links = self.lock();
        let mut warn_at = Instant::now() + WARN_EVERY;
        loop {
            let full = Self::full(&links, self.window);
            if full.is_empty() {
                break;
            }
            let (guard, timeout) = self
                .changed
                .wait_timeout(links, WARN_EVERY.min(Duration::from_secs(1)))
                .unwrap_or_else(|e| e.into_inner());
            links = guard;
            if timeout.timed_out() && Instant::now() >= warn_at {
                tracing::warn!(producer, waiting_for = ?full, window = self.window, "consumers have taken none of a full window of messages; waiting for their credit");
                warn_at = Instant::now() + WARN_EVERY;
            }
        }
        for l in links.values_mut() {
            l.sent += 1;
        }
        // Numbered under the lock: numbers follow the order of the puts.
        self.numbered
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed)
            + 1
    }

    /// A consumer's credit arrived. Credits of unknown consumers (applications, which are
    /// never waited for) are ignored.
    pub fn credit(&self, consumer: &str, credit: Credit) {
        let mut links = self.lock();
        let Some(l) = links.get_mut(consumer) else {
            return;
        };
        match l.instance {
            Some(i) if i == credit.instance => l.taken = l.taken.max(credit.taken),
            Some(_) => {
                // A restarted consumer: its credit names the last message it got, so what it
                // missed is not outstanding any more.
                tracing::info!(consumer, "consumer restarted; its credit starts again");
                l.instance = Some(credit.instance);
                // Numbers are the producer's: never back (what it sent meanwhile was
                // forgiven when the consumer came back).
                l.taken = l.taken.max(credit.taken);
            }
            None => {
                l.instance = Some(credit.instance);
                l.taken = l.taken.max(credit.taken);
            }
        }
        drop(links);
        self.changed.notify_all();
    }

    /// A consumer's liveliness changed: a gone consumer is not waited for.
    pub fn alive(&self, consumer: &str, alive: bool) {
        let mut links = self.lock();
        if let Some(l) = links.get_mut(consumer)
            && l.alive != alive
        {
            if alive {
                // Back (reconnected, or restarted): what was sent while it was gone went
                // nowhere and will never be credited. Waiting for it would hold this producer
                // for ever, since the consumer gets nothing new to credit.
                l.taken = l.sent;
            } else {
                tracing::warn!(
                    consumer,
                    outstanding = l.outstanding(),
                    "consumer gone; not waiting for its credit until it is back"
                );
            }
            l.alive = alive;
        }
        drop(links);
        self.changed.notify_all();
    }

    /// Messages sent to `consumer` that it has not yet counted.
    pub fn outstanding(&self, consumer: &str) -> Option<u64> {
        self.lock().get(consumer).map(Link::outstanding)
    }
}

/// Per producer, the number of the latest message a consumer took and the last it told, and
/// when to tell it.
#[derive(Debug)]
pub struct Taken {
    instance: u64,
    every: u64,
    counts: BTreeMap<String, (u64, u64)>,
}

impl Taken {
    pub fn new(instance: u64, window: usize) -> Self {
        Self {
            instance,
            every: ack_every(window),
            counts: BTreeMap::new(),
        }
    }

    /// Notes message `number` of `producer` taken into the queue; the credit to send, when due.
    pub fn take(&mut self, producer: &str, number: u64) -> Option<Credit> {
        let (taken, told) = self.counts.entry(producer.to_string()).or_default();
        if number < *taken {
            // The producer restarted and numbers from 1 again.
            *told = 0;
        }
        *taken = number;
        if *taken - *told >= self.every {
            *told = *taken;
            return Some(Credit {
                instance: self.instance,
                taken: *taken,
            });
        }
        None
    }

    /// Whether some producer has messages taken but not yet told.
    pub fn untold(&self) -> bool {
        self.counts.values().any(|(taken, told)| taken > told)
    }

    /// Credits for every producer with messages taken but not yet told.
    pub fn flush(&mut self) -> Vec<(String, Credit)> {
        let instance = self.instance;
        self.counts
            .iter_mut()
            .filter(|(_, (taken, told))| taken > told)
            .map(|(p, (taken, told))| {
                *told = *taken;
                (
                    p.clone(),
                    Credit {
                        instance,
                        taken: *taken,
                    },
                )
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn set(ids: &[&str]) -> BTreeSet<String> {
        ids.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn credit_round_trips_and_rejects_garbage() {
        let c = Credit {
            instance: 7,
            taken: 1024,
        };
        assert_eq!(Credit::decode(&c.encode()), Some(c));
        assert_eq!(Credit::decode(b"7"), None);
        assert_eq!(Credit::decode(b"x 1"), None);
        assert_eq!(Credit::decode(&[0xff, 0x20, 0x31]), None);
    }

    #[test]
    fn a_consumer_tells_every_quarter_window() {
        let mut t = Taken::new(1, 8);
        let told: Vec<u64> = (1..=9)
            .filter_map(|n| t.take("p", n))
            .map(|c| c.taken)
            .collect();
        assert_eq!(told, vec![2, 4, 6, 8]);
        // Each producer is counted apart.
        assert_eq!(t.take("q", 1), None);
        // What is not told yet goes out on a flush, once.
        let flushed: Vec<(String, u64)> =
            t.flush().into_iter().map(|(p, c)| (p, c.taken)).collect();
        assert_eq!(flushed, vec![("p".to_string(), 9), ("q".to_string(), 1)]);
        assert!(t.flush().is_empty() && !t.untold());
        // Numbers lost on the way are skipped; a restarted producer numbers from 1 again.
        assert_eq!(t.take("p", 20).map(|c| c.taken), Some(20));
        assert_eq!(t.take("p", 1), None);
        assert_eq!(t.take("p", 2).map(|c| c.taken), Some(2));
    }

    /// The producer stops at a full window and goes on when credit arrives, from another thread.
    #[test]
    fn a_full_window_waits_for_credit() {
        let gate = Arc::new(Gate::new(&set(&["a", "b"]), 3));
        for _ in 0..3 {
            gate.acquire("p");
        }
        assert_eq!(gate.outstanding("a"), Some(3));
        let (done_tx, done_rx) = flume::bounded(1);
        let g = gate.clone();
        let t = std::thread::spawn(move || {
            g.acquire("p");
            let _ = done_tx.send(());
        });
        // "a" grants credit, "b" does not: still waiting.
        gate.credit(
            "a",
            Credit {
                instance: 1,
                taken: 3,
            },
        );
        assert!(done_rx.recv_timeout(Duration::from_millis(200)).is_err());
        gate.credit(
            "b",
            Credit {
                instance: 9,
                taken: 1,
            },
        );
        assert!(done_rx.recv_timeout(Duration::from_secs(10)).is_ok());
        t.join().unwrap();
        assert_eq!(gate.outstanding("a"), Some(1));
        assert_eq!(gate.outstanding("b"), Some(3));
        // An application's credit changes nothing.
        gate.credit(
            "app",
            Credit {
                instance: 1,
                taken: 99,
            },
        );
        assert_eq!(gate.outstanding("app"), None);
    }

    #[test]
    fn a_gone_consumer_is_not_waited_for_and_a_restarted_one_starts_again() {
        let gate = Gate::new(&set(&["a"]), 2);
        assert_eq!(gate.acquire("p"), 1);
        assert_eq!(gate.acquire("p"), 2);
        gate.alive("a", false);
        assert_eq!(gate.acquire("p"), 3); // would wait forever if "a" were still counted
        assert_eq!(gate.outstanding("a"), Some(3));
        // Back: messages 2 and 3 went nowhere; they are not waited for (else the producer,
        // with a full window, would wait for a consumer that gets nothing to credit).
        gate.alive("a", true);
        assert_eq!(gate.outstanding("a"), Some(0));
        // A late credit for message 1 changes nothing; message 4 is outstanding until credited
        // by number.
        gate.credit(
            "a",
            Credit {
                instance: 1,
                taken: 1,
            },
        );
        assert_eq!(gate.acquire("p"), 4);
        assert_eq!(gate.outstanding("a"), Some(1));
        gate.credit(
            "a",
            Credit {
                instance: 1,
                taken: 4,
            },
        );
        assert_eq!(gate.outstanding("a"), Some(0));
        // Restart: a new instance, whose first credit names the last message it got.
        gate.acquire("p");
        gate.credit(
            "a",
            Credit {
                instance: 2,
                taken: 5,
            },
        );
        assert_eq!(gate.outstanding("a"), Some(0));
        // A stale credit of the current instance never moves the count back.
        gate.credit(
            "a",
            Credit {
                instance: 2,
                taken: 0,
            },
        );
        assert_eq!(gate.outstanding("a"), Some(0));
    }
}
