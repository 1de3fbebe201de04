//! Runs components: all of a pipeline in one process (`touchdown run`) or one of them
//! (`touchdown stage ID`), each on its own thread, connected through one bus (zenoh here; any
//! backend of [`crate::bus::Bus`] through [`run_on`]).
//!
//! Start-up: every selected component is built first (a bad file or config fails here, before
//! anything runs), then subscribes its inputs and announces itself alive
//! (`touchdown/<site>/health/<id>` on zenoh); a component starts producing only once every
//! consumer of its output (per the pipeline file) is alive and has answered its probe on the
//! output's own key ([`crate::bus::Bus::await_routes`]), so no message is published before it
//! can be heard.
//! End: before the bus closes, each producer waits (up to `startup_timeout`) for its consumers'
//! receipts of its end of stream ([`crate::bus::Bus::receipts`]), because closing drops what is
//! still queued on the links.
//! Shutdown: the first SIGINT/SIGTERM stops the sources (in `stage` mode of a non-source, the
//! stage itself); the rest drain and end on end-of-stream. A second signal stops every
//! component, each after handing on what it had already queued.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use thiserror::Error;
use tracing::{Instrument, error, info, info_span};

use crate::bus::iceoryx2::Iceoryx2Bus;
use crate::bus::in_process::InProcessBus;
use crate::bus::in_process_config::InProcess;
use crate::bus::memory::Hub;
use crate::bus::routed::RoutedBus;
use crate::bus::zenoh::ZenohBus;
use crate::bus::{Bus, BusError, Transport};
use crate::component::{BuildError, Component, ComponentError, Counters, Io, Probe};
use crate::core::msg::{Stats, now_ns};
use crate::pipeline::{Entry, Pipeline, Role};

#[derive(Debug, Error)]
pub enum RunError {
    #[error("no component {0:?} in the pipeline")]
    UnknownComponent(String),
    #[error("no component runs on host {0:?} (see the pipeline's [hosts] sections)")]
    NoHost(String),
    #[error("component {id:?} ({type_name}) cannot start")]
    Build {
        id: String,
        type_name: String,
        source: BuildError,
    },
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("cannot start the runtime: {0}")]
    Runtime(String),
    #[error("{} component(s) failed: {}", .0.len(), .0.join("; "))]
    Failed(Vec<String>),
}

/// What one component did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ComponentReport {
    pub id: String,
    pub type_name: String,
    pub counters: Counters,
    pub seconds: f64,
    pub error: Option<String>,
}

/// Runs `only` (one component id) or every component of `p` until they end, on zenoh.
///
/// A `stage` process whose links are local to its host (`[bus] local = "iceoryx2"`) takes
/// shared memory for those and zenoh for the rest; `run` keeps every link in its one process,
/// straight from component to component (`[bus] in_process`), zenoh serving applications.
pub fn run(p: &Pipeline, only: Option<&str>) -> Result<Vec<ComponentReport>, RunError> {
    let built = build(p, only)?;
    let bus = ZenohBus::open(&p.bus, &p.site)?;
    info!(site = %p.site, listen = ?p.bus.listen, connect = ?p.bus.connect, "bus open");
    let routes = p.routes(only);
    match only {
        Some(id) if routes.any_local() => {
            let local: Vec<String> = routes
                .topics
                .iter()
                .filter(|(_, t)| **t == Transport::Iceoryx2)
                .map(|(topic, _)| topic.to_string())
                .collect();
            let shm = Iceoryx2Bus::open(&p.bus.iceoryx2, &p.site, &format!("{}/{id}", p.site))?;
            info!(
                ?local,
                "shared memory (iceoryx2) for the links local to this host"
            );
            run_on(&RoutedBus::new(bus, shm, routes), p, built)
        }
        None if p.bus.in_process == InProcess::Direct => {
            let ids: BTreeSet<String> = built.iter().map(|(e, _)| e.id.clone()).collect();
            let local = p.in_process_topics(&ids);
            info!(
                links = local.len(),
                "links between this process's components go direct"
            );
            let outputs = built
                .iter()
                .map(|(e, _)| (e.id.clone(), e.output.clone()))
                .collect();
            let direct = Hub::new().bus(&p.site);
            run_on(&InProcessBus::new(bus, direct, local, outputs), p, built)
        }
        _ => run_on(&bus, p, built),
    }
}

/// Runs host `host`'s share of `p` (`[hosts.<host>]`) in this process, on `p.bus` (the host's
/// bus: see [`Pipeline::host_bus`]). Links between its components stay in the process.
pub fn run_host(p: &Pipeline, host: &str) -> Result<Vec<ComponentReport>, RunError> {
    let mine: Vec<&Entry> = p
        .components
        .iter()
        .filter(|e| e.host.as_deref() == Some(host))
        .collect();
    if mine.is_empty() {
        return Err(RunError::NoHost(host.to_string()));
    }
    let built = build_entries(p, mine)?;
    let bus = ZenohBus::open(&p.bus, &p.site)?;
    info!(site = %p.site, host, connect = ?p.bus.connect, identity = ?p.bus.identity, "bus open");
    run_on(&bus, p, built)
}

/// A built component of a pipeline.
pub type Built<'p> = (&'p Entry, Box<dyn Component>);

/// Builds `only` (one component id) or every component of `p`, before anything touches a bus:
/// start-up problems fail here.
pub fn build<'p>(p: &'p Pipeline, only: Option<&str>) -> Result<Vec<Built<'p>>, RunError> {
    let selected: Vec<&Entry> = match only {
        Some(id) => vec![
            p.entry(id)
                .ok_or_else(|| RunError::UnknownComponent(id.to_string()))?,
        ],
        None => p.components.iter().collect(),
    };
    build_entries(p, selected)
}

fn build_entries<'p>(
    p: &'p Pipeline,
    selected: Vec<&'p Entry>,
) -> Result<Vec<Built<'p>>, RunError> {
    let mut built = Vec::new();
    for e in selected {
        let c = p.build(e).map_err(|source| RunError::Build {
            id: e.id.clone(),
            type_name: e.type_name.clone(),
            source,
        })?;
        built.push((e, c));
    }
    Ok(built)
}

struct Running {
    id: String,
    type_name: String,
    role: Role,
    stop: Option<flume::Sender<()>>,
    handle: tokio::task::JoinHandle<(Counters, Option<String>, f64)>,
}

/// Runs built components of `p` on `bus` until they end, then closes the bus.
pub fn run_on(
    bus: &dyn Bus,
    p: &Pipeline,
    built: Vec<Built>,
) -> Result<Vec<ComponentReport>, RunError> {
    let mut prepared = Vec::new();
    let mut declared = Vec::new();
    let mut drains = Vec::new();
    for (e, c) in built {
        let (tx, rx) = flume::bounded(p.bus.queue);
        let mut subs = Vec::new();
        let mut inputs = Vec::new();
        for (i, t) in e.inputs.iter().enumerate() {
            subs.push(bus.subscribe(t, &e.id, i, tx.clone())?);
            inputs.push((t.clone(), p.producers(t)));
        }
        drop(tx);
        let output = e
            .output
            .as_ref()
            .map(|t| bus.output(t, &e.id, &p.consumers(t)))
            .transpose()?;
        if let Some(t) = &e.output {
            drains.push(bus.receipts(&e.id, p.consumers(t))?);
        }
        declared.push(bus.announce(&e.id)?);
        let (stop_tx, stop_rx) = flume::bounded::<()>(1);
        let mut io = Io::new(&e.id, &p.site, rx, stop_rx, inputs, output);
        if e.config.forwards_shared_memory() {
            let exports = e
                .inputs
                .iter()
                .map(|t| bus.export(t))
                .collect::<Result<Vec<_>, _>>()?;
            // The applications it waits for confirm each forwarded end of stream, so this
            // process closes only after they have everything.
            let clients = p.external_consumers(e);
            if !clients.is_empty() {
                for (t, x) in e.inputs.iter().zip(&exports) {
                    if x.is_some() {
                        for producer in p.producers(t) {
                            drains.push(bus.export_receipts(&producer, clients.clone())?);
                        }
                    }
                }
            }
            io.set_exports(exports);
        }
        prepared.push((e, c, io, subs, stop_tx));
    }

    // Producers wait for their consumers (which may be other processes) to be alive.
    // And a gateway for the applications it forwards to.
    let consumers: BTreeSet<String> = prepared
        .iter()
        .filter_map(|(e, ..)| e.output.as_ref())
        .flat_map(|t| p.consumers(t))
        .chain(prepared.iter().flat_map(|(e, ..)| p.external_consumers(e)))
        .collect();
    info!(waiting_for = ?consumers, "waiting for consumers");
    let timeout = Duration::from_secs_f64(p.bus.startup_timeout);
    bus.await_alive(&consumers, timeout)?;
    // Alive is not yet reachable: each output's data must be heard by each of its consumers.
    // One deadline for all outputs, so a process waits startup_timeout at most, not per output.
    let deadline = Instant::now() + timeout;
    for (e, ..) in &prepared {
        if let Some(t) = &e.output {
            let left = deadline.saturating_duration_since(Instant::now());
            bus.await_routes(t, &e.id, &p.consumers(t), left)?;
        }
    }
    info!("routes to consumers checked");

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| RunError::Runtime(e.to_string()))?;
    let probes: Vec<Watched> = prepared
        .iter()
        .map(|(e, _, io, ..)| Watched {
            id: e.id.clone(),
            type_name: e.type_name.clone(),
            host: e.host.clone(),
            probe: io.probe(),
        })
        .collect();
    let (stop_stats, stats_stopped) = flume::bounded::<()>(0);
    let (reports, failed, signals) = std::thread::scope(|scope| {
        if p.bus.stats_every > 0.0 {
            let every = Duration::from_secs_f64(p.bus.stats_every);
            let probes = &probes;
            scope.spawn(move || publish_stats(bus, &p.site, probes, every, stats_stopped));
        }
        let out = run_components(&rt, prepared);
        drop(stop_stats);
        out
    });
    finish(bus, drains, declared, timeout, reports, failed, signals)
}

type Prepared<'p> = (
    &'p Entry,
    Box<dyn Component>,
    Io,
    Vec<crate::bus::Declared>,
    flume::Sender<()>,
);

/// A component as its stats snapshots name it.
struct Watched {
    id: String,
    type_name: String,
    host: Option<String>,
    probe: Probe,
}

/// Publishes every component's counters every `every` until `stop` closes (every component
/// has ended), then once more. A snapshot the bus cannot send is logged and skipped: stats never stop a run.
fn publish_stats(
    bus: &dyn Bus,
    site: &str,
    probes: &[Watched],
    every: Duration,
    stop: flume::Receiver<()>,
) {
    let mut next = Instant::now() + every;
    loop {
        let last = !matches!(
            stop.recv_deadline(next),
            Err(flume::RecvTimeoutError::Timeout)
        );
        for Watched {
            id,
            type_name,
            host,
            probe,
        } in probes
        {
            let c = probe.counters();
            let (queue, capacity) = probe.queue();
            let (running_s, ended) = probe.running();
            let stats = Stats {
                site: site.to_string(),
                component: id.clone(),
                type_name: type_name.clone(),
                received: c.received,
                sent: c.sent,
                dropped: c.dropped,
                dropped_by_vehicle: c.dropped_by_vehicle,
                queue: queue as u64,
                queue_capacity: capacity as u64,
                running_s,
                ended,
                at_ns: now_ns(),
                host: host.clone(),
                lag_s: probe.lag(),
            };
            if let Err(e) = bus.publish_stats(&stats) {
                tracing::debug!(component = %id, "stats not published: {e}");
            }
        }
        if last {
            return;
        }
        next += every;
    }
}

type Outcome = (Vec<ComponentReport>, Vec<String>, u32);

/// Runs the prepared components, each on a blocking thread, until they end.
fn run_components(rt: &tokio::runtime::Runtime, prepared: Vec<Prepared>) -> Outcome {
    rt.block_on(async {
        let mut running = Vec::new();
        for (e, c, mut io, subs, stop_tx) in prepared {
            let span = info_span!("component", id = %e.id, r#type = %e.type_name);
            let name = e.id.clone();
            let handle = tokio::task::spawn_blocking(move || {
                name_thread(&name);
                let _enter = span.enter();
                let started = Instant::now();
                info!("started");
                let mut err = c.run(&mut io).err().map(|e: ComponentError| e.to_string());
                if let Err(e) = io.finish() {
                    err.get_or_insert(e.to_string());
                }
                drop(subs);
                let secs = started.elapsed().as_secs_f64();
                match &err {
                    Some(e) => error!(error = %e, "stopped with an error"),
                    None => info!(counters = ?io.counters(), seconds = secs, "ended"),
                }
                (io.counters(), err, secs)
            });
            running.push(Running {
                id: e.id.clone(),
                type_name: e.type_name.clone(),
                role: e.role,
                stop: Some(stop_tx),
                handle,
            });
        }
        let signals = supervise(&mut running)
            .instrument(info_span!("runtime"))
            .await;
        let mut reports = Vec::new();
        let mut failed = Vec::new();
        for r in running {
            let (counters, error, seconds) = match r.handle.await {
                Ok(v) => v,
                Err(e) => (Counters::default(), Some(format!("panicked: {e}")), 0.0),
            };
            if let Some(e) = &error {
                failed.push(format!("{}: {e}", r.id));
            }
            reports.push(ComponentReport {
                id: r.id,
                type_name: r.type_name,
                counters,
                seconds,
                error,
            });
        }
        (reports, failed, signals)
    })
}

/// Names the calling thread after its component, so `top -H`, `ps -L` and `perf report --sort
/// comm` show where a process's CPU goes by component. Best effort: Linux keeps 15 bytes.
fn name_thread(id: &str) {
    let mut name: String = id.chars().take(15).collect();
    while name.len() > 15 {
        name.pop();
    }
    if let Err(e) = std::fs::write("/proc/thread-self/comm", name) {
        tracing::debug!(error = %e, "thread not named");
    }
}

/// After the components: waits for end-of-stream receipts, closes the bus, reports.
fn finish(
    bus: &dyn Bus,
    drains: Vec<Box<dyn crate::bus::Receipts>>,
    declared: Vec<crate::bus::Declared>,
    timeout: Duration,
    reports: Vec<ComponentReport>,
    failed: Vec<String>,
    signals: u32,
) -> Result<Vec<ComponentReport>, RunError> {
    // Closing the bus drops what is still queued on its links: first let every consumer
    // confirm it has each producer's end of stream (and so all before it). Not after a second
    // signal, which asks to stop now.
    let drain_for = if signals > 1 { Duration::ZERO } else { timeout };
    for d in drains {
        let missing = d.wait(drain_for);
        if !missing.is_empty() {
            tracing::warn!(consumers = ?missing, "no receipt of the end of stream from these consumers (stopped or gone?): what was still in flight to them may be lost");
        }
    }
    drop(declared);
    bus.close();
    if failed.is_empty() {
        Ok(reports)
    } else {
        Err(RunError::Failed(failed))
    }
}

/// Waits for every component to end, turning signals into stops; returns how many signals came.
async fn supervise(running: &mut [Running]) -> u32 {
    let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
        Ok(s) => Some(s),
        Err(e) => {
            error!("cannot watch SIGTERM: {e}");
            None
        }
    };
    let mut signals = 0;
    loop {
        if running.iter().all(|r| r.handle.is_finished()) {
            return signals;
        }
        let got_signal = tokio::select! {
            _ = tokio::signal::ctrl_c() => true,
            _ = async { match term.as_mut() { Some(t) => { t.recv().await; } None => std::future::pending().await } } => true,
            _ = tokio::time::sleep(Duration::from_millis(50)) => false,
        };
        if !got_signal {
            continue;
        }
        signals += 1;
        let has_sources = running
            .iter()
            .any(|r| r.role == Role::Source && r.stop.is_some());
        for r in running.iter_mut() {
            // Dropping the sender is the stop: every wait on it returns at once.
            if signals > 1 || !has_sources || r.role == Role::Source {
                r.stop.take();
            }
        }
        info!(signals, "stop requested");
    }
}
