//! The demo pipeline in one process, over a real zenoh session, into real Parquet files.

use crate::common;

use std::collections::{BTreeMap, HashMap};

use touchdown::analysis::report::compute;
use touchdown::core::msg::{HORIZON, Position, Prediction, Window};
use touchdown::core::resample::secs_to_ns;
use touchdown::formats::flight_log::read_flights;
use touchdown::formats::message_tables::read_table;

/// Truth at time `g` from the raw flight, written independently of the resampler: linear
/// interpolation between the samples around `g`, none across a gap longer than `max_gap`.
fn truth_at(samples: &[(i64, [f64; 3])], g: i64, max_gap: i64) -> Option<[f64; 3]> {
    let i = samples.partition_point(|(t, _)| *t < g);
    let (t1, p1) = *samples.get(i)?;
    if t1 == g {
        return Some(p1);
    }
    let (t0, p0) = *samples.get(i.checked_sub(1)?)?;
    if t1 - t0 > max_gap {
        return None;
    }
    let f = (g - t0) as f64 / (t1 - t0) as f64;
    Some(std::array::from_fn(|k| p0[k] + (p1[k] - p0[k]) * f))
}

#[test]
fn demo_pipeline_writes_every_position_once_and_reports_what_a_recomputation_gives() {
    let out = tempfile::tempdir().unwrap();
    let p = common::demo(out.path(), &[]);
    let reports = touchdown::runtime::run(&p, None).unwrap();
    let by_id: HashMap<&str, _> = reports.iter().map(|r| (r.id.as_str(), r)).collect();

    // Every replayed position is in the table exactly once.
    let flights = read_flights(&common::root().join("data/demo/flights.parquet"), &[]).unwrap();
    let mut want: BTreeMap<(String, i64, u64), [u64; 3]> = BTreeMap::new();
    for f in &flights.flights {
        for (i, (t, p)) in f.samples.iter().enumerate() {
            want.insert(
                (f.id.clone(), secs_to_ns(*t), i as u64),
                p.map(f64::to_bits),
            );
        }
    }
    let positions: Vec<Position> = read_table(out.path()).unwrap();
    assert_eq!(positions.len(), flights.rows());
    assert_eq!(by_id["replay"].counters.sent as usize, flights.rows());
    let have: BTreeMap<(String, i64, u64), [u64; 3]> = positions
        .iter()
        .map(|p| {
            (
                (p.vehicle.clone(), p.t_ns, p.seq),
                p.point().map(f64::to_bits),
            )
        })
        .collect();
    assert_eq!(have.len(), positions.len(), "a position was written twice");
    assert_eq!(have, want);

    // Every prediction has its window, and every window its prediction.
    let windows: Vec<Window> = read_table(out.path()).unwrap();
    let predictions: Vec<Prediction> = read_table(out.path()).unwrap();
    assert!(windows.len() > 1000, "only {} windows", windows.len());
    let wkeys: std::collections::HashSet<_> = windows
        .iter()
        .map(|w| (&w.vehicle, w.seq, w.t_last_ns))
        .collect();
    let mut per_model: BTreeMap<&str, usize> = BTreeMap::new();
    for pr in &predictions {
        assert!(
            wkeys.contains(&(&pr.vehicle, pr.window_seq, pr.t_last_ns)),
            "orphan prediction {pr:?}"
        );
        *per_model.entry(pr.model.as_str()).or_default() += 1;
    }
    // Every model answered every window; GMR also gave a covariance per point, the GAN samples.
    assert_eq!(
        per_model,
        BTreeMap::from([
            ("cv", windows.len()),
            ("gan", windows.len()),
            ("gmr", windows.len())
        ])
    );
    assert!(
        predictions
            .iter()
            .filter(|p| p.model == "gan")
            .all(|p| p.samples.as_ref().is_some_and(|s| s.len() == 20))
    );
    assert!(
        predictions
            .iter()
            .filter(|p| p.model == "gmr")
            .all(|p| p.cov.as_ref().is_some_and(|c| c.len() == HORIZON))
    );

    // The discriminator scored every prediction once, and the real future of every window that
    // has one (those the report evaluates).
    let scores: Vec<touchdown::core::msg::Score> = read_table(out.path()).unwrap();
    let mut scored: BTreeMap<(&str, &str, u64), usize> = BTreeMap::new();
    for s in &scores {
        assert!(s.score.is_finite());
        *scored
            .entry((s.model.as_str(), s.vehicle.as_str(), s.window_seq))
            .or_default() += 1;
    }
    assert!(
        scored.values().all(|n| *n == 1),
        "a trajectory was scored twice"
    );
    for pr in &predictions {
        assert!(
            scored.contains_key(&(pr.model.as_str(), pr.vehicle.as_str(), pr.window_seq)),
            "{pr:?} not scored"
        );
    }
    let truths = scored.keys().filter(|k| k.0 == "truth").count();

    // The report's numbers equal an independent recomputation from the raw flights.
    let report = compute(out.path(), 3).unwrap();
    assert_eq!(report.models.len(), 3);
    let cv = report.models.iter().find(|m| m.model == "cv").unwrap();
    let raw: HashMap<&str, Vec<(i64, [f64; 3])>> = flights
        .flights
        .iter()
        .map(|f| {
            (
                f.id.as_str(),
                f.samples
                    .iter()
                    .map(|(t, p)| (secs_to_ns(*t), *p))
                    .collect(),
            )
        })
        .collect();
    let mut errors = vec![Vec::new(); HORIZON];
    let mut incomplete = 0;
    for pr in predictions.iter().filter(|p| p.model == "cv") {
        let dt = secs_to_ns(pr.dt);
        let fut: Option<Vec<[f64; 3]>> = (1..=HORIZON as i64)
            .map(|k| {
                truth_at(
                    &raw[pr.vehicle.as_str()],
                    pr.t_last_ns + k * dt,
                    secs_to_ns(0.5),
                )
            })
            .collect();
        match fut {
            None => incomplete += 1,
            Some(f) => {
                for ((errs, p), t) in errors.iter_mut().zip(&pr.points).zip(&f) {
                    errs.push(touchdown::core::stats::dist(p, t));
                }
            }
        }
    }
    assert!(incomplete > 0, "the ends of flights have no future");
    assert_eq!(cv.incomplete, incomplete);
    assert_eq!(cv.evaluated, windows.len() - incomplete);
    assert_eq!(cv.orphan, 0);
    assert_eq!(truths, cv.evaluated);
    assert_eq!(report.scores.len(), 4);
    for (k, (errs, have)) in errors.iter().zip(&cv.per_point).enumerate() {
        let m = touchdown::core::stats::MeanStd::of(errs);
        assert!(
            (m.mean - have.mean).abs() < 1e-12,
            "point {k}: {} vs {}",
            m.mean,
            have.mean
        );
        assert!((m.std - have.std).abs() < 1e-12);
    }
    // And constant velocity is worse further ahead, as it must be on curved tracks.
    assert!(cv.per_point[9].mean > cv.per_point[0].mean);
}

#[test]
fn simulated_traffic_flows_through_the_same_stages() {
    let out = tempfile::tempdir().unwrap();
    let text = format!(
        r#"
site = "sim"
[bus]
listen = []
[[sources]]
id = "sim"
type = "simulate"
output = "position"
kind = "vertical"
vehicles = 3
count = 9
rate = 0
seed = 42
[[stages]]
id = "window"
type = "window"
input = "position"
output = "window"
dt = 1.0
max_gap = 1.5
[[stages]]
id = "cv"
type = "cv"
input = "window"
output = "prediction/cv"
[[sinks]]
id = "parquet"
type = "parquet"
inputs = ["position", "window", "prediction/cv"]
dir = "{}"
"#,
        out.path().display()
    );
    let p =
        touchdown::pipeline::Pipeline::parse(&text, std::path::Path::new("sim.toml"), &[]).unwrap();
    touchdown::runtime::run(&p, None).unwrap();
    let positions: Vec<Position> = read_table(out.path()).unwrap();
    let windows: Vec<Window> = read_table(out.path()).unwrap();
    // 9 flights of 20 ticks; 11 windows each (ending at steps 9..19).
    assert_eq!(positions.len(), 9 * 20);
    assert_eq!(windows.len(), 9 * 11);
    // The window ending at step 9 of a flight is the paper's observed half.
    let vehicles: std::collections::BTreeSet<_> =
        positions.iter().map(|p| p.vehicle.clone()).collect();
    assert_eq!(vehicles.len(), 9);
    let report = compute(out.path(), 0).unwrap();
    assert_eq!(report.models[0].evaluated, 9); // only the step-9 windows have 10 future ticks
}

#[test]
fn every_shipped_pipeline_file_checks() {
    let mut n = 0;
    for e in std::fs::read_dir(common::root().join("pipelines")).unwrap() {
        let path = e.unwrap().path();
        if path.extension().is_some_and(|x| x == "toml") {
            let p = touchdown::pipeline::Pipeline::load(&path, &[])
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(!p.components.is_empty());
            n += 1;
        }
    }
    assert!(n >= 3);
}

/// The runtime is backend-agnostic: the whole demo over the in-memory bus gives the same tables
/// and report as over zenoh (every prediction is seeded; only wall-clock stamps differ, and the
/// report reads none of them).
#[test]
fn the_demo_over_the_in_memory_bus_reports_what_it_does_over_zenoh() {
    use touchdown::analysis::report::render::{Format, render};
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let over_zenoh = common::demo(a.path(), &[]);
    touchdown::runtime::run(&over_zenoh, None).unwrap();
    let in_memory = common::demo(b.path(), &[]);
    let hub = touchdown::bus::memory::Hub::new();
    let built = touchdown::runtime::build(&in_memory, None).unwrap();
    let reports = touchdown::runtime::run_on(&hub.bus(&in_memory.site), &in_memory, built).unwrap();
    assert!(reports.iter().all(|r| r.error.is_none()), "{reports:?}");
    // The report names its directory; the rest must be the same to the last digit.
    let report = |dir: &std::path::Path| {
        render(&compute(dir, 0).unwrap(), Format::Json).replace(&dir.display().to_string(), "DIR")
    };
    let (z, m) = (report(a.path()), report(b.path()));
    assert!(z.contains("\"gan\"") && z.contains("\"truth\""), "{z}");
    assert_eq!(z, m);
    let rows = |dir: &std::path::Path| {
        (
            read_table::<Position>(dir).unwrap().len(),
            read_table::<Window>(dir).unwrap().len(),
            read_table::<Prediction>(dir).unwrap().len(),
        )
    };
    assert_eq!(rows(a.path()), rows(b.path()));
}
