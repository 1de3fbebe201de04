//! Runs one built component over the in-memory bus, as the runtime would over zenoh: what the
//! component unit tests use (`in -> component -> out`, with its counters).

use std::collections::BTreeSet;
use std::time::Duration;

use std::path::Path;

use super::{BuildCx, Component, ComponentError, Counters, Io, UpstreamDt};
use crate::bus::memory::Hub;
use crate::bus::{Bus, BusError, Delivery, Publish, Topic};
use crate::core::msg::AnyMessage;

/// The producer id the harness feeds every input as.
pub const FEEDER: &str = "feeder";

/// What a component did: its output in order, and its counters.
#[derive(Debug)]
pub struct Driven {
    pub output: Vec<(String, AnyMessage)>,
    pub counters: Counters,
    pub result: Result<(), ComponentError>,
}

/// The build context of one component under test: site `t`, id its type, relative paths from
/// `base_dir`.
pub fn cx<'a>(
    base_dir: &'a Path,
    type_name: &'a str,
    inputs: &'a [Topic],
    output: Option<&'a Topic>,
    upstream_dt: UpstreamDt,
) -> BuildCx<'a> {
    BuildCx {
        base_dir,
        site: "t",
        id: type_name,
        type_name,
        inputs,
        output,
        upstream_dt,
    }
}

impl Driven {
    /// Panics with the component's error if it failed.
    pub fn assert_ran(&self) {
        if let Err(e) = &self.result {
            panic!("the component failed: {e}");
        }
    }

    /// The output messages of type `M`, in order.
    pub fn messages<M: crate::core::msg::Data>(&self) -> Vec<M> {
        self.output
            .iter()
            .filter_map(|(_, m)| M::from_any(m.clone()))
            .collect()
    }
}

/// Runs `component` (id `id`, site `site`) with `inputs` (each topic with the messages fed on it,
/// by vehicle, in order) and `output`, until it ends: the feeder ends every input after its
/// messages. `queue` is the component's input queue, as `bus.queue` sets it.
pub fn drive(
    component: Box<dyn Component>,
    site: &str,
    inputs: &[(Topic, Vec<(String, AnyMessage)>)],
    output: Option<&Topic>,
    queue: usize,
) -> Result<Driven, BusError> {
    drive_on(component, site, inputs, output, queue, Vec::new())
}

/// What reached the zenoh face of a gateway under [`drive_exporting`], per forwarded topic, in
/// order, and the producers whose end of stream was forwarded.
#[derive(Debug, Default)]
pub struct Faced {
    pub data: Vec<(Topic, String, AnyMessage)>,
    pub ended: Vec<(Topic, String)>,
}

/// Runs a gateway as [`drive`] does, the inputs whose `exported` entry is true forwarded onto
/// a second in-memory hub that stands for the zenoh face, where an application subscribes.
pub fn drive_exporting(
    component: Box<dyn Component>,
    site: &str,
    inputs: &[(Topic, Vec<(String, AnyMessage)>)],
    exported: &[bool],
) -> Result<(Driven, Faced), BusError> {
    let face = Hub::new().bus(site);
    let (tx, rx) = flume::unbounded();
    let mut subs = Vec::new();
    let mut exports: Vec<Option<Box<dyn Publish>>> = Vec::new();
    let mut faced = Vec::new();
    for (i, (t, _)) in inputs.iter().enumerate() {
        if exported.get(i).copied().unwrap_or(false) {
            subs.push(face.subscribe(t, "application", faced.len(), tx.clone())?);
            faced.push(t.clone());
            exports.push(Some(face.publisher(t)?));
        } else {
            exports.push(None);
        }
    }
    drop(tx);
    let driven = drive_on(component, site, inputs, None, 16, exports)?;
    let mut got = Faced::default();
    while got.ended.len() < faced.len() {
        match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(Delivery::Data {
                input,
                vehicle,
                payload,
                ..
            }) => {
                if let crate::bus::Payload::Value(m) = payload {
                    got.data.push((faced[input].clone(), vehicle, *m));
                }
            }
            Ok(Delivery::End {
                input, producer, ..
            }) => got.ended.push((faced[input].clone(), producer)),
            Err(_) => break,
        }
    }
    drop(subs);
    Ok((driven, got))
}

fn drive_on(
    component: Box<dyn Component>,
    site: &str,
    inputs: &[(Topic, Vec<(String, AnyMessage)>)],
    output: Option<&Topic>,
    queue: usize,
    exports: Vec<Option<Box<dyn Publish>>>,
) -> Result<Driven, BusError> {
    let hub = Hub::new();
    let bus = hub.bus(site);
    let id = "under-test";
    // The output's consumer: unbounded, so the component never waits on the harness.
    let (out_tx, out_rx) = flume::unbounded();
    // Without an output the sender is dropped here, so reading the output ends at once.
    let _collector = output
        .map(|t| bus.subscribe(t, "collector", 0, out_tx))
        .transpose()?;
    let (tx, rx) = flume::bounded(queue);
    let mut subs = Vec::new();
    let mut wiring = Vec::new();
    for (i, (t, _)) in inputs.iter().enumerate() {
        subs.push(bus.subscribe(t, id, i, tx.clone())?);
        wiring.push((t.clone(), BTreeSet::from([FEEDER.to_string()])));
    }
    drop(tx);
    let publisher = output.map(|t| bus.publisher(t)).transpose()?;
    let (stop_tx, stop_rx) = flume::bounded::<()>(1);
    let mut io = Io::new(id, site, rx, stop_rx, wiring, publisher);
    if !exports.is_empty() {
        io.set_exports(exports);
    }
    let (result, counters) = std::thread::scope(|s| {
        let runner = s.spawn(move || {
            let mut result = component.run(&mut io);
            if let Err(e) = io.finish() {
                result = result.and(Err(e.into()));
            }
            (result, io.counters())
        });
        // Fed from this thread while the component reads: a small queue makes the feeder wait.
        for (t, msgs) in inputs {
            let mut p = bus.publisher(t)?;
            for (vehicle, m) in msgs {
                p.put(vehicle, m.as_outgoing())?;
            }
            p.end(FEEDER)?;
        }
        let got = runner
            .join()
            .unwrap_or_else(|_| (Err(ComponentError::Panicked), Counters::default()));
        Ok::<_, BusError>(got)
    })?;
    drop(stop_tx);
    drop(subs);
    let mut out = Vec::new();
    // Everything the component published is queued before its end of stream.
    while let Ok(d) = out_rx.recv_timeout(Duration::from_secs(30)) {
        match d {
            Delivery::Data {
                vehicle, payload, ..
            } => {
                if let crate::bus::Payload::Value(m) = payload {
                    out.push((vehicle, *m));
                }
            }
            Delivery::End { .. } => break,
        }
    }
    Ok(Driven {
        output: out,
        counters,
        result,
    })
}
