//! Stage `window`: per vehicle, resamples the irregular track at a fixed `dt` and emits the
//! last 10 points as a [`crate::core::msg::Window`] at every `stride`-th new grid point, by the
//! pure core [`crate::predict::windower`] (its config, [`WindowConfig`], is this stage's).
//!
//! Samples the core refuses (non-finite, out of order, duplicate time, unknown or invalid
//! vehicle, over `max_vehicles`) are dropped and counted by reason, as are payloads whose vehicle
//! differs from their key's. Memory per vehicle is one resampler and 10 points. End of input:
//! ends after the last window; nothing is held back, because a window is emitted as soon as its
//! last point exists.

use std::time::Instant;

use tracing::info;

use crate::bus::Topic;
use crate::component::spec::{Declare, Role, Spec};
use crate::component::{BuildCx, BuildError, Component, ComponentError, Io};
use crate::core::msg::Position;
pub use crate::predict::windower::WindowConfig;
use crate::predict::windower::Windower;

impl Spec for WindowConfig {
    fn problems(&self) -> Vec<String> {
        WindowConfig::problems(self)
    }

    fn accepts(&self, t: &Topic) -> bool {
        *t == Topic::Position
    }

    fn emits(&self, t: &Topic) -> bool {
        *t == Topic::Window
    }

    fn output_dt(&self) -> Option<f64> {
        Some(self.dt)
    }

    fn component(&self, cx: &BuildCx) -> Result<Box<dyn Component>, BuildError> {
        Ok(Box::new(self.build(cx)?))
    }
}

impl Declare for WindowConfig {
    const TYPE: &'static str = "window";
    const ROLE: Role = Role::Stage;
}

impl WindowConfig {
    pub fn build(&self, _cx: &BuildCx) -> Result<WindowStage, BuildError> {
        Ok(WindowStage {
            windower: Windower::new(self.clone()),
        })
    }
}

pub struct WindowStage {
    windower: Windower,
}

impl Component for WindowStage {
    fn run(mut self: Box<Self>, io: &mut Io) -> Result<(), ComponentError> {
        while let Some(m) = io.recv() {
            let pos = match m.payload.decode::<Position>() {
                Ok(p) if p.vehicle == m.vehicle => p,
                Ok(p) => {
                    io.drop_msg(
                        "vehicle_mismatch",
                        format!("key says {}, payload {}", m.vehicle, p.vehicle),
                    );
                    continue;
                }
                Err(e) => {
                    io.drop_msg("malformed", e);
                    continue;
                }
            };
            match self.windower.push(&pos, Instant::now()) {
                Ok(windows) => {
                    for w in &windows {
                        io.publish(&w.vehicle, w)?;
                    }
                }
                Err(d) => io.drop_msg(d.reason, d.detail),
            }
        }
        info!(
            resets = self.windower.resets,
            evicted = self.windower.evicted,
            new_tracks = self.windower.new_tracks,
            ended = self.windower.ended,
            vehicles = self.windower.vehicles(),
            "window stage done"
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::bus::Topic;
    use crate::component::UpstreamDt;
    use crate::component::harness::{cx, drive};
    use crate::core::msg::{AnyMessage, Window};
    use crate::core::resample::secs_to_ns;

    fn pos(vehicle: &str, t: f64) -> Position {
        Position {
            site: "t".into(),
            vehicle: vehicle.into(),
            source: "test".into(),
            frame: "site-enu".into(),
            t_ns: secs_to_ns(t),
            recv_ns: 0,
            seq: 0,
            track: 0,
            end_of_track: false,
            x: t,
            y: 2.0 * t,
            z: 1.0,
        }
    }

    /// Over the in-memory bus, with a queue of 2: the windows the core makes, in order; a
    /// payload whose vehicle is not its key's, one of another type and an out-of-order sample
    /// are each counted by reason.
    #[test]
    fn publishes_the_cores_windows_and_counts_every_refusal() {
        let cfg: WindowConfig = toml::from_str("dt = 0.1").expect("config");
        let cx = cx(
            Path::new("."),
            "window",
            &[Topic::Position],
            Some(&Topic::Window),
            UpstreamDt::None,
        );
        let stage = cfg.build(&cx).expect("build");
        let mut msgs: Vec<(String, AnyMessage)> = (0..=40)
            .map(|i| {
                (
                    "a".to_string(),
                    AnyMessage::Position(pos("a", i as f64 * 0.05)),
                )
            })
            .collect();
        msgs.insert(5, ("a".into(), AnyMessage::Position(pos("b", 0.3))));
        msgs.insert(
            6,
            (
                "a".into(),
                AnyMessage::Score(crate::core::msg::Score {
                    site: "t".into(),
                    vehicle: "a".into(),
                    model: "m".into(),
                    scorer: "s".into(),
                    window_seq: 0,
                    t_last_ns: 0,
                    score: 0.0,
                    window_created_ns: 0,
                    scored_ns: 0,
                }),
            ),
        );
        msgs.push(("a".into(), AnyMessage::Position(pos("a", 1.0))));
        let d = drive(
            Box::new(stage),
            "t",
            &[(Topic::Position, msgs)],
            Some(&Topic::Window),
            2,
        )
        .unwrap();
        d.assert_ran();
        let windows = d.messages::<Window>();
        // Grid 0.0..=2.0 is 21 points: windows end at 0.9, 1.0, ..., 2.0.
        assert_eq!(windows.len(), 12);
        assert_eq!(windows[0].t_last_ns, 900_000_000);
        assert!(windows.iter().enumerate().all(|(i, w)| w.seq == i as u64));
        assert!((windows[11].points[9][1] - 4.0).abs() < 1e-9);
        assert_eq!(d.counters.dropped.get("vehicle_mismatch"), Some(&1));
        assert_eq!(d.counters.dropped.get("malformed"), Some(&1));
        assert_eq!(d.counters.dropped.get("out_of_order"), Some(&1));
        assert_eq!(d.counters.received, 44);
        assert_eq!(d.counters.sent, 12);
    }
}
