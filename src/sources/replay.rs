//! Source `replay`: plays recorded flight logs as live positions.
//!
//! Each flight of the log (`flight_id,t,x,y,z`, CSV or Parquet) becomes one vehicle. On the
//! flight clock (the default) all flights start together: a sample is due
//! `(t - t_first_of_its_flight) / speed` seconds after the start. On the log clock
//! (`clock = "log"`) every flight keeps its place on the log's own time line: a sample is due
//! `(t - t_first_of_the_log) / speed`, so a flight that starts 12 s into the log starts 12 s
//! after the first, and pairs of vehicles meet as they were recorded to. `speed = 0` plays as fast as the pipeline takes them: publishing blocks under
//! back-pressure, so nothing is dropped. Vehicle time is the log's own `t`. Rows that cannot be
//! read are dropped, counted and logged at load. At the end of the log, or on stop, the source
//! ends and the runtime publishes end of stream.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use serde::Deserialize;
use tracing::info;

use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io};
use crate::core::msg::{Position, now_ns};
use crate::core::resample::secs_to_ns;
use crate::formats::flight_log::{FlightLog, read_flights};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayConfig {
    /// Flight log, `.csv` or `.parquet`; relative to the pipeline file.
    pub path: PathBuf,
    /// Flights to play (all if empty).
    #[serde(default)]
    pub flights: Vec<String>,
    /// Real-time factor; 0 plays as fast as the pipeline accepts.
    #[serde(default = "default_speed")]
    pub speed: f64,
    /// Frame name put on every position.
    #[serde(default = "default_frame")]
    pub frame: String,
    /// Which time line the flights are played on.
    #[serde(default)]
    pub clock: Clock,
}

/// The time line a replay plays its flights on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// Every flight starts at once, from its own first sample.
    #[default]
    Flight,
    /// All flights on the log's common clock, from the log's first sample.
    Log,
}

fn default_speed() -> f64 {
    1.0
}
pub fn default_frame() -> String {
    "site-enu".to_string()
}

impl Spec for ReplayConfig {
    fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        if !(self.speed >= 0.0 && self.speed.is_finite()) {
            out.push(format!(
                "speed = {} must be >= 0 (0 = as fast as possible)",
                self.speed
            ));
        }
        out
    }

    fn emits(&self, t: &Topic) -> bool {
        *t == Topic::Position
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for ReplayConfig {
    const TYPE: &'static str = "replay";
    const ROLE: Role = Role::Source;
}

impl ReplayConfig {
    pub fn build(&self, cx: &BuildCx) -> Result<Replay, BuildError> {
        let path = cx.resolve(&self.path);
        let flights = read_flights(&path, &self.flights)?;
        info!(path = %path.display(), flights = flights.flights.len(), rows = flights.rows(), "replay loaded");
        Ok(Replay {
            cfg: self.clone(),
            flights,
        })
    }
}

pub struct Replay {
    cfg: ReplayConfig,
    flights: FlightLog,
}

impl Component for Replay {
    fn run(self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        for (reason, n) in &self.flights.dropped {
            io.add_drops(reason, *n);
        }
        let flights = &self.flights.flights;
        // Merge flights by their time since their own first sample (or the log's, on its
        // clock); within a flight, file order.
        let firsts: Vec<f64> = flights
            .iter()
            .map(|f| f.samples.first().map(|s| s.0).unwrap_or(0.0))
            .collect();
        let t0: Vec<f64> = match self.cfg.clock {
            Clock::Flight => firsts,
            Clock::Log => {
                let first = firsts.iter().copied().fold(f64::INFINITY, f64::min);
                vec![if first.is_finite() { first } else { 0.0 }; flights.len()]
            }
        };
        let due = |f: usize, i: usize| secs_to_ns(flights[f].samples[i].0 - t0[f]);
        let mut heap: BinaryHeap<Reverse<(i64, usize, usize)>> = flights
            .iter()
            .enumerate()
            .filter(|(_, fl)| !fl.samples.is_empty())
            .map(|(f, _)| Reverse((due(f, 0), f, 0)))
            .collect();
        let start = Instant::now();
        let source = io.id().to_string();
        let site = io.site().to_string();
        while let Some(Reverse((rel_ns, f, i))) = heap.pop() {
            if self.cfg.speed > 0.0 {
                let wait = Duration::from_secs_f64((rel_ns.max(0) as f64 / 1e9) / self.cfg.speed);
                if !io.sleep_until(start + wait) {
                    break;
                }
            } else if io.stop_requested() {
                break;
            }
            let fl = &flights[f];
            let (t, p) = fl.samples[i];
            let pos = Position {
                site: site.clone(),
                vehicle: fl.id.clone(),
                source: source.clone(),
                frame: self.cfg.frame.clone(),
                t_ns: secs_to_ns(t),
                recv_ns: now_ns(),
                seq: i as u64,
                track: 0,
                end_of_track: false,
                x: p[0],
                y: p[1],
                z: p[2],
            };
            io.publish(&fl.id, &pos)?;
            if i + 1 < fl.samples.len() {
                // Out-of-order stamps keep file order: never due before the previous row.
                heap.push(Reverse((due(f, i + 1).max(rel_ns), f, i + 1)));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::bus::Topic;
    use crate::component::UpstreamDt;
    use crate::component::harness::{Driven, cx, drive};
    use crate::formats::flight_log::{LoggedFlight, read_flights, write_flights_parquet};

    /// Over the in-memory bus, as fast as it is taken (queue of 1): every row of the log, the
    /// flights merged by time since their own start, each row's seq its index in its flight,
    /// and a row that cannot be read counted by reason.
    #[test]
    fn plays_every_row_in_due_order_and_counts_unreadable_ones() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("f.csv");
        std::fs::write(
            &log,
            "flight_id,t,x,y,z\nb,10.0,1,1,1\na,0.0,0,0,0\nb,10.2,2,2,2\na,0.1,3,3,3\na,zz,0,0,0\na,0.3,4,4,4\n",
        )
        .unwrap();
        let (d, _) = play(&log, "speed = 0");
        let got: Vec<(String, u64, f64)> = d
            .messages::<Position>()
            .into_iter()
            .map(|p| (p.vehicle, p.seq, p.x))
            .collect();
        // Due at (t - t_first of its flight): b 0, a 0 (a tie goes to the flight seen first),
        // a 0.1, b 0.2, a 0.3.
        let want = [
            ("b", 0, 1.0),
            ("a", 0, 0.0),
            ("a", 1, 3.0),
            ("b", 1, 2.0),
            ("a", 2, 4.0),
        ];
        assert_eq!(got, want.map(|(v, s, x)| (v.to_string(), s, x)).to_vec());
        assert_eq!(d.counters.sent, 5);
        assert_eq!(
            d.counters.dropped.values().sum::<u64>(),
            1,
            "{:?}",
            d.counters.dropped
        );
    }

    /// Plays `log` with `extra` config lines over the in-memory bus (queue of 1), with the
    /// wall time it took.
    fn play(log: &Path, extra: &str) -> (Driven, Duration) {
        let cfg: ReplayConfig =
            toml::from_str(&format!("path = {:?}\n{extra}", log.display().to_string())).unwrap();
        let cx = cx(
            Path::new("."),
            "replay",
            &[],
            Some(&Topic::Position),
            UpstreamDt::None,
        );
        let src = cfg.build(&cx).expect("build");
        let start = Instant::now();
        let d = drive(Box::new(src), "t", &[], Some(&Topic::Position), 1).unwrap();
        let took = start.elapsed();
        d.assert_ran();
        (d, took)
    }

    /// (vehicle, seq) in the order played.
    fn order(d: &Driven) -> Vec<(String, u64)> {
        d.messages::<Position>()
            .into_iter()
            .map(|p| (p.vehicle, p.seq))
            .collect()
    }

    /// On the log clock a flight that starts 10 s into the log plays after the first flight's
    /// rows before then (on the flight clock both start at once), and the pace is the log's:
    /// at speed 100 its 10.2 s take at least 0.102 s.
    #[test]
    fn the_log_clock_keeps_each_flights_offset() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("f.csv");
        std::fs::write(
            &log,
            "flight_id,t,x,y,z\nb,10.0,1,1,1\na,0.0,0,0,0\nb,10.2,2,2,2\na,0.1,3,3,3\na,10.1,4,4,4\n",
        )
        .unwrap();
        let want = |v: &[(&str, u64)]| -> Vec<(String, u64)> {
            v.iter().map(|(a, b)| (a.to_string(), *b)).collect()
        };
        let flight = order(&play(&log, "speed = 0").0);
        assert_eq!(
            flight,
            want(&[("b", 0), ("a", 0), ("a", 1), ("b", 1), ("a", 2)])
        );
        let on_log = order(&play(&log, "speed = 0\nclock = \"log\"").0);
        assert_eq!(
            on_log,
            want(&[("a", 0), ("a", 1), ("b", 0), ("a", 2), ("b", 1)])
        );
        let (paced, took) = play(&log, "speed = 100\nclock = \"log\"");
        assert_eq!(order(&paced), on_log);
        assert!(took >= Duration::from_millis(102), "{took:?}");
        let bad = toml::from_str::<ReplayConfig>("path = \"f.csv\"\nclock = \"wall\"")
            .unwrap_err()
            .to_string();
        assert!(bad.contains("wall") && bad.contains("log"), "{bad}");
    }

    #[test]
    fn csv_and_parquet_logs_read_the_same_and_selection_is_checked() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("f.csv");
        std::fs::write(
            &csv,
            "flight_id,t,x,y,z\nb,0.5,1,2,3\na,0.1,4,5,6\nb,0.4,7,8,9\n",
        )
        .unwrap();
        let f = read_flights(&csv, &[]).unwrap();
        // Flights in order of first appearance, samples in file order (out-of-order kept for the
        // window stage to judge).
        assert_eq!(
            f.flights,
            vec![
                LoggedFlight {
                    id: "b".into(),
                    samples: vec![(0.5, [1.0, 2.0, 3.0]), (0.4, [7.0, 8.0, 9.0])]
                },
                LoggedFlight {
                    id: "a".into(),
                    samples: vec![(0.1, [4.0, 5.0, 6.0])]
                },
            ]
        );
        let pq = dir.path().join("f.parquet");
        write_flights_parquet(&pq, &f.flights).unwrap();
        assert_eq!(read_flights(&pq, &[]).unwrap().flights, f.flights);
        assert_eq!(read_flights(&pq, &["a".into()]).unwrap().flights.len(), 1);
        let e = read_flights(&pq, &["zz".into()]).unwrap_err().to_string();
        assert!(e.contains("zz") && e.contains("f.parquet"), "{e}");
    }
}
