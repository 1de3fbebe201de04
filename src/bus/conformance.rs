//! The bus contract as checks that run against any backend (see [`super`] for the contract).
//! Each check returns what went wrong instead of panicking, so that the suite's own negative
//! controls ([`Lossy`], [`Reordering`]) can show it fails a backend that breaks the contract.
//! `tests/integration/bus.rs` runs it for every backend.

use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

use super::{Bus, BusError, Declared, Delivery, Publish, Receipts, Topic};
use crate::core::msg::{HORIZON, Outgoing, Window};

/// Watchdog of every wait in the suite (a hang fails the check, it is no performance figure).
const WATCHDOG: Duration = Duration::from_secs(30);

/// How a backend makes the two ends of a link: a consumer's bus and a producer's bus on one
/// site (two sessions, two processes' views).
pub trait Backend {
    fn name(&self) -> String;
    fn pair(&self, site: &str) -> (Box<dyn Bus>, Box<dyn Bus>);
}

/// One check of the contract.
type Check = fn(&dyn Backend) -> Result<(), String>;

/// One check's result.
#[derive(Debug)]
pub struct Outcome {
    pub check: &'static str,
    pub result: Result<(), String>,
}

/// Runs every check against `backend`.
pub fn run(backend: &dyn Backend) -> Vec<Outcome> {
    let checks: [(&'static str, Check); 6] = [
        ("order per producer", order_per_producer),
        ("back-pressure without loss", backpressure_without_loss),
        (
            "a stopped consumer holds its producer",
            stopped_consumer_holds_producer,
        ),
        ("end of stream after all data", end_after_all_data),
        ("receipts", receipts),
        ("a missing consumer is named", missing_consumer_named),
    ];
    checks
        .into_iter()
        .map(|(check, f)| Outcome {
            check,
            result: f(backend),
        })
        .collect()
}

fn window(vehicle: &str, seq: u64) -> Window {
    Window {
        site: "conformance".into(),
        vehicle: vehicle.into(),
        frame: "site-enu".into(),
        dt: 0.1,
        max_gap: 0.5,
        points: [[seq as f64, 0.0, 0.0]; HORIZON],
        t_last_ns: seq as i64,
        seq,
        track: 0,
        created_ns: 0,
    }
}

fn ids(v: &[&str]) -> BTreeSet<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// A consumer `sink` on the window topic with a queue of `queue`, and a producer `src` past
/// both start-up waits.
struct Link {
    _consumer: Box<dyn Bus>,
    producer: Box<dyn Bus>,
    rx: flume::Receiver<Delivery>,
    _declared: Vec<Declared>,
}

fn link(b: &dyn Backend, site: &str, queue: usize) -> Result<Link, String> {
    let (consumer, producer) = b.pair(site);
    let (tx, rx) = flume::bounded(queue);
    let e = |e: BusError| e.to_string();
    let sub = consumer
        .subscribe(&Topic::Window, "sink", 0, tx)
        .map_err(e)?;
    let alive = consumer.announce("sink").map_err(e)?;
    producer.await_alive(&ids(&["sink"]), WATCHDOG).map_err(e)?;
    producer
        .await_routes(&Topic::Window, "src", &ids(&["sink"]), WATCHDOG)
        .map_err(e)?;
    Ok(Link {
        _consumer: consumer,
        producer,
        rx,
        _declared: vec![sub, alive],
    })
}

/// Reads until the end of stream: the data as (vehicle, seq), and the producer that ended.
fn read_to_end(rx: &flume::Receiver<Delivery>) -> Result<(Vec<(String, u64)>, String), String> {
    let mut data = Vec::new();
    loop {
        match rx.recv_timeout(WATCHDOG) {
            Ok(Delivery::Data {
                vehicle, payload, ..
            }) => {
                let w = payload.decode::<Window>().map_err(|e| e.to_string())?;
                data.push((vehicle, w.seq));
            }
            Ok(Delivery::End { producer, .. }) => return Ok((data, producer)),
            Err(e) => {
                return Err(format!(
                    "no end of stream after {} messages: {e}",
                    data.len()
                ));
            }
        }
    }
}

fn publish(p: &mut dyn Publish, vehicle: &str, seq: u64) -> Result<(), String> {
    p.put(vehicle, Outgoing::Window(&window(vehicle, seq)))
        .map_err(|e| e.to_string())
}

fn order_per_producer(b: &dyn Backend) -> Result<(), String> {
    let l = link(b, "conf-order", 4096)?;
    let mut p = l
        .producer
        .output(&Topic::Window, "src", &ids(&["sink"]))
        .map_err(|e| e.to_string())?;
    let vehicles = ["a", "b", "c"];
    for seq in 0..300 {
        for v in vehicles {
            publish(p.as_mut(), v, seq)?;
        }
    }
    p.end("src").map_err(|e| e.to_string())?;
    let (data, _) = read_to_end(&l.rx)?;
    let mut next: BTreeMap<String, u64> = BTreeMap::new();
    for (v, seq) in &data {
        let want = next.entry(v.clone()).or_insert(0);
        if *seq != *want {
            return Err(format!("{v}: seq {seq} where {want} was next"));
        }
        *want += 1;
    }
    for v in vehicles {
        let got = next.get(v).copied().unwrap_or(0);
        if got != 300 {
            return Err(format!("{v}: {got} of 300 messages"));
        }
    }
    Ok(())
}

fn backpressure_without_loss(b: &dyn Backend) -> Result<(), String> {
    // A queue of 2 and 2000 messages: the producer must wait for the consumer, many times.
    let l = link(b, "conf-pressure", 2)?;
    let mut p = l
        .producer
        .output(&Topic::Window, "src", &ids(&["sink"]))
        .map_err(|e| e.to_string())?;
    let n = 2000u64;
    let sent = std::thread::scope(|s| {
        let producer = s.spawn(move || -> Result<(), String> {
            for seq in 0..n {
                publish(p.as_mut(), "a", seq)?;
            }
            p.end("src").map_err(|e| e.to_string())
        });
        let got = read_to_end(&l.rx);
        let sent = producer
            .join()
            .unwrap_or_else(|_| Err("producer panicked".into()));
        sent.and(got)
    })?;
    let (data, _) = sent;
    let seqs: Vec<u64> = data.iter().map(|(_, s)| *s).collect();
    if seqs.len() as u64 != n {
        return Err(format!("{} of {n} messages arrived", seqs.len()));
    }
    if seqs.iter().enumerate().any(|(i, s)| *s != i as u64) {
        return Err("messages arrived out of order under back-pressure".into());
    }
    Ok(())
}

/// A consumer that reads nothing must stop its producer long before everything is sent (no
/// unbounded buffer anywhere between them), and then get all of it in order.
fn stopped_consumer_holds_producer(b: &dyn Backend) -> Result<(), String> {
    let l = link(b, "conf-hold", 2)?;
    let mut p = l
        .producer
        .output(&Topic::Window, "src", &ids(&["sink"]))
        .map_err(|e| e.to_string())?;
    let n = 5000u64;
    let (progress_tx, progress) = flume::unbounded::<u64>();
    std::thread::scope(|s| {
        let producer = s.spawn(move || -> Result<(), String> {
            for seq in 0..n {
                publish(p.as_mut(), "a", seq)?;
                let _ = progress_tx.send(seq + 1);
            }
            p.end("src").map_err(|e| e.to_string())
        });
        // The producer goes quiet when it waits; a second without progress is the sign.
        let mut sent = 0;
        while let Ok(k) = progress.recv_timeout(Duration::from_secs(1)) {
            sent = k;
            if sent == n {
                break;
            }
        }
        let held = if sent == n {
            Err(format!(
                "the producer sent all {n} messages to a consumer that read none"
            ))
        } else {
            Ok(())
        };
        let got = read_to_end(&l.rx);
        let joined = producer
            .join()
            .unwrap_or_else(|_| Err("producer panicked".into()));
        held?;
        joined?;
        let (data, _) = got?;
        if data.len() as u64 != n || data.iter().enumerate().any(|(i, (_, s))| *s != i as u64) {
            return Err(format!(
                "{} of {n} messages arrived, or out of order, after the hold",
                data.len()
            ));
        }
        Ok(())
    })
}

fn end_after_all_data(b: &dyn Backend) -> Result<(), String> {
    let l = link(b, "conf-end", 4096)?;
    let mut p = l
        .producer
        .output(&Topic::Window, "src", &ids(&["sink"]))
        .map_err(|e| e.to_string())?;
    for seq in 0..500 {
        publish(p.as_mut(), "a", seq)?;
    }
    p.end("src").map_err(|e| e.to_string())?;
    let (data, producer) = read_to_end(&l.rx)?;
    if producer != "src" {
        return Err(format!("end of stream names {producer:?}, not \"src\""));
    }
    if data.len() != 500 {
        return Err(format!(
            "end of stream after {} of 500 messages",
            data.len()
        ));
    }
    Ok(())
}

fn receipts(b: &dyn Backend) -> Result<(), String> {
    let l = link(b, "conf-receipts", 4096)?;
    let e = |e: BusError| e.to_string();
    let confirmed = l.producer.receipts("src", ids(&["sink"])).map_err(e)?;
    let with_ghost = l
        .producer
        .receipts("src", ids(&["ghost", "sink"]))
        .map_err(e)?;
    let mut p = l
        .producer
        .output(&Topic::Window, "src", &ids(&["sink"]))
        .map_err(e)?;
    publish(p.as_mut(), "a", 0)?;
    p.end("src").map_err(e)?;
    read_to_end(&l.rx)?;
    let missing = confirmed.wait(WATCHDOG);
    if !missing.is_empty() {
        return Err(format!("no receipt from {missing:?}"));
    }
    // The ghost never confirms: only it is named, after a short wait.
    let missing = with_ghost.wait(Duration::from_millis(300));
    if missing != ["ghost"] {
        return Err(format!(
            "missing receipts {missing:?}, expected [\"ghost\"]"
        ));
    }
    Ok(())
}

fn missing_consumer_named(b: &dyn Backend) -> Result<(), String> {
    let l = link(b, "conf-missing", 16)?;
    let short = Duration::from_millis(300);
    match l.producer.await_alive(&ids(&["ghost", "sink"]), short) {
        Err(BusError::StartupTimeout { missing, .. }) if missing == ["ghost"] => {}
        other => {
            return Err(format!(
                "await_alive with a ghost gave {other:?}, expected StartupTimeout naming only it"
            ));
        }
    }
    match l
        .producer
        .await_routes(&Topic::Window, "src", &ids(&["ghost", "sink"]), short)
    {
        Err(BusError::NoRoute { missing, .. }) if missing == ["ghost"] => Ok(()),
        other => Err(format!(
            "await_routes with a ghost gave {other:?}, expected NoRoute naming only it"
        )),
    }
}

/// A negative control: `inner`'s producers lose every 10th message.
pub struct Lossy<B>(pub B);
/// A negative control: `inner`'s producers swap every two messages.
pub struct Reordering<B>(pub B);

impl<B: Backend> Backend for Lossy<B> {
    fn name(&self) -> String {
        format!("lossy {}", self.0.name())
    }
    fn pair(&self, site: &str) -> (Box<dyn Bus>, Box<dyn Bus>) {
        let (c, p) = self.0.pair(site);
        (
            c,
            Box::new(Wrapped {
                inner: p,
                lossy: true,
            }),
        )
    }
}

impl<B: Backend> Backend for Reordering<B> {
    fn name(&self) -> String {
        format!("reordering {}", self.0.name())
    }
    fn pair(&self, site: &str) -> (Box<dyn Bus>, Box<dyn Bus>) {
        let (c, p) = self.0.pair(site);
        (
            c,
            Box::new(Wrapped {
                inner: p,
                lossy: false,
            }),
        )
    }
}

struct Wrapped {
    inner: Box<dyn Bus>,
    lossy: bool,
}

impl Bus for Wrapped {
    fn name(&self) -> &'static str {
        "wrapped"
    }
    fn subscribe(
        &self,
        topic: &Topic,
        consumer: &str,
        input: usize,
        queue: flume::Sender<Delivery>,
    ) -> Result<Declared, BusError> {
        self.inner.subscribe(topic, consumer, input, queue)
    }
    fn publisher(&self, topic: &Topic) -> Result<Box<dyn Publish>, BusError> {
        Ok(Box::new(Faulty {
            inner: self.inner.publisher(topic)?,
            lossy: self.lossy,
            count: 0,
            held: None,
        }))
    }
    fn output(
        &self,
        topic: &Topic,
        producer: &str,
        consumers: &BTreeSet<String>,
    ) -> Result<Box<dyn Publish>, BusError> {
        Ok(Box::new(Faulty {
            inner: self.inner.output(topic, producer, consumers)?,
            lossy: self.lossy,
            count: 0,
            held: None,
        }))
    }
    fn announce(&self, component: &str) -> Result<Declared, BusError> {
        self.inner.announce(component)
    }
    fn await_alive(&self, ids: &BTreeSet<String>, timeout: Duration) -> Result<(), BusError> {
        self.inner.await_alive(ids, timeout)
    }
    fn await_routes(
        &self,
        topic: &Topic,
        producer: &str,
        consumers: &BTreeSet<String>,
        timeout: Duration,
    ) -> Result<(), BusError> {
        self.inner.await_routes(topic, producer, consumers, timeout)
    }
    fn receipts(
        &self,
        producer: &str,
        consumers: BTreeSet<String>,
    ) -> Result<Box<dyn Receipts>, BusError> {
        self.inner.receipts(producer, consumers)
    }
    fn publish_stats(&self, stats: &crate::core::msg::Stats) -> Result<(), BusError> {
        self.inner.publish_stats(stats)
    }
    fn close(&self) {
        self.inner.close()
    }
}

struct Faulty {
    inner: Box<dyn Publish>,
    lossy: bool,
    count: u64,
    held: Option<(String, Window)>,
}

impl Publish for Faulty {
    fn topic(&self) -> &Topic {
        self.inner.topic()
    }
    fn put(&mut self, vehicle: &str, msg: Outgoing<'_>) -> Result<(), BusError> {
        self.count += 1;
        if self.lossy {
            return match self.count % 10 {
                0 => Ok(()),
                _ => self.inner.put(vehicle, msg),
            };
        }
        // Reordering: hold every odd message and send it after the next one.
        let Outgoing::Window(w) = msg else {
            return self.inner.put(vehicle, msg);
        };
        match self.held.take() {
            None => {
                self.held = Some((vehicle.to_string(), w.clone()));
                Ok(())
            }
            Some((v, held)) => {
                self.inner.put(vehicle, msg)?;
                self.inner.put(&v, Outgoing::Window(&held))
            }
        }
    }
    fn end(&mut self, producer: &str) -> Result<(), BusError> {
        if let Some((v, held)) = self.held.take() {
            self.inner.put(&v, Outgoing::Window(&held))?;
        }
        self.inner.end(producer)
    }
}
