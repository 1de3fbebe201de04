//! Fixed-layout payloads for the iceoryx2 backend ([`super::iceoryx2`]): the same fields
//! and meaning as the JSON schemas of `schemas/wire/`, as `#[repr(C)]` structs that iceoryx2
//! can place in shared memory, and the tested conversions to and from the message types.
//!
//! Text is a fixed buffer and its length (ids are at most 64 bytes, by [`validate_id`]; frame
//! and model-version names at most 64 too). Prediction samples have a fixed maximum,
//! [`MAX_SAMPLES`]: a slice payload would let the size vary, but iceoryx2 reallocates a slice
//! service's buffers when a sample outgrows them, and a fixed maximum keeps every sample the
//! same size (one allocation, known at start-up); the GAN stage draws 20 by default.

use iceoryx2::prelude::*;
use thiserror::Error;

use crate::core::msg::{AnyMessage, HORIZON, Outgoing, Point, Position, Prediction, Score, Window};

/// Most samples a prediction carries over shared memory.
pub const MAX_SAMPLES: usize = 64;
/// Longest text field, bytes.
pub const TEXT: usize = 64;

#[derive(Debug, Error, PartialEq)]
pub enum LayoutError {
    #[error("{field} is {len} bytes, at most {TEXT} fit in shared memory")]
    TooLong { field: &'static str, len: usize },
    #[error("{n} samples, at most {MAX_SAMPLES} fit in shared memory")]
    TooManySamples { n: usize },
    #[error("{field} is not UTF-8")]
    NotUtf8 { field: &'static str },
    #[error("a {got} message on a {want} service")]
    WrongType {
        want: &'static str,
        got: &'static str,
    },
}

/// A message type as it travels in shared memory.
pub trait Shm: ZeroCopySend + Copy + std::fmt::Debug + Send + Sync + 'static {
    /// Schema id of the JSON form (the same fields).
    const SCHEMA: &'static str;
    fn from_outgoing(m: &Outgoing<'_>) -> Result<Self, LayoutError>;
    fn to_any(&self) -> Result<AnyMessage, LayoutError>;
    /// A payload that carries nothing (frames that are no data: probes, ends of stream).
    fn blank() -> Self;
}

fn wrong(want: &'static str, m: &Outgoing<'_>) -> LayoutError {
    LayoutError::WrongType {
        want,
        got: m.to_owned().schema(),
    }
}

macro_rules! shm {
    ($shm:ident, $variant:ident, $schema:literal) => {
        impl Shm for $shm {
            const SCHEMA: &'static str = $schema;
            fn from_outgoing(m: &Outgoing<'_>) -> Result<Self, LayoutError> {
                match m {
                    Outgoing::$variant(v) => Self::from_msg(v),
                    other => Err(wrong($schema, other)),
                }
            }
            fn to_any(&self) -> Result<AnyMessage, LayoutError> {
                self.to_msg().map(AnyMessage::$variant)
            }
            fn blank() -> Self {
                Self::BLANK
            }
        }
    };
}
shm!(PositionShm, Position, "touchdown.position.v2");
shm!(WindowShm, Window, "touchdown.window.v2");
shm!(PredictionShm, Prediction, "touchdown.prediction.v1");
shm!(ScoreShm, Score, "touchdown.score.v1");

/// Frame kinds of [`Frame::kind`].
/// Whether `topic`'s messages have a shared-memory layout. Judgements (`error/<model>`) and
/// accuracy figures do not: they are few, for applications, and always travel over zenoh.
pub fn has_layout(topic: &crate::bus::Topic) -> bool {
    use crate::bus::Topic;
    matches!(
        topic,
        Topic::Position | Topic::Window | Topic::Prediction { .. } | Topic::Score
    )
}

pub mod kind {
    pub const DATA: u8 = 0;
    pub const END: u8 = 1;
    pub const PROBE: u8 = 2;
}

/// The user header of every data sample: what the frame is, which vehicle it is about (data),
/// and which producer sent it (probes and ends of stream).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("touchdown.frame.v1")]
#[repr(C)]
pub struct Frame {
    pub kind: u8,
    pub vehicle: Text,
    pub from: Text,
}

impl Default for Frame {
    fn default() -> Self {
        Self {
            kind: kind::DATA,
            vehicle: Text::EMPTY,
            from: Text::EMPTY,
        }
    }
}

/// A string of at most [`TEXT`] bytes.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Text {
    len: u8,
    bytes: [u8; TEXT],
}

impl Text {
    pub const EMPTY: Text = Text {
        len: 0,
        bytes: [0; TEXT],
    };

    pub fn new(field: &'static str, s: &str) -> Result<Self, LayoutError> {
        let b = s.as_bytes();
        if b.len() > TEXT {
            return Err(LayoutError::TooLong {
                field,
                len: b.len(),
            });
        }
        let mut bytes = [0u8; TEXT];
        bytes[..b.len()].copy_from_slice(b);
        Ok(Self {
            len: b.len() as u8,
            bytes,
        })
    }

    pub fn get(&self, field: &'static str) -> Result<String, LayoutError> {
        let n = usize::from(self.len).min(TEXT);
        std::str::from_utf8(&self.bytes[..n])
            .map(str::to_string)
            .map_err(|_| LayoutError::NotUtf8 { field })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("touchdown.position.v2")]
#[repr(C)]
pub struct PositionShm {
    pub site: Text,
    pub vehicle: Text,
    pub source: Text,
    pub frame: Text,
    pub t_ns: i64,
    pub recv_ns: i64,
    pub seq: u64,
    pub track: u32,
    pub end_of_track: bool,
    pub point: [f64; 3],
}

impl PositionShm {
    const BLANK: Self = Self {
        site: Text::EMPTY,
        vehicle: Text::EMPTY,
        source: Text::EMPTY,
        frame: Text::EMPTY,
        t_ns: 0,
        recv_ns: 0,
        seq: 0,
        track: 0,
        end_of_track: false,
        point: [0.0; 3],
    };

    pub fn from_msg(p: &Position) -> Result<Self, LayoutError> {
        Ok(Self {
            site: Text::new("site", &p.site)?,
            vehicle: Text::new("vehicle", &p.vehicle)?,
            source: Text::new("source", &p.source)?,
            frame: Text::new("frame", &p.frame)?,
            t_ns: p.t_ns,
            recv_ns: p.recv_ns,
            seq: p.seq,
            track: p.track,
            end_of_track: p.end_of_track,
            point: p.point(),
        })
    }

    pub fn to_msg(&self) -> Result<Position, LayoutError> {
        Ok(Position {
            site: self.site.get("site")?,
            vehicle: self.vehicle.get("vehicle")?,
            source: self.source.get("source")?,
            frame: self.frame.get("frame")?,
            t_ns: self.t_ns,
            recv_ns: self.recv_ns,
            seq: self.seq,
            track: self.track,
            end_of_track: self.end_of_track,
            x: self.point[0],
            y: self.point[1],
            z: self.point[2],
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("touchdown.window.v2")]
#[repr(C)]
pub struct WindowShm {
    pub site: Text,
    pub vehicle: Text,
    pub frame: Text,
    pub dt: f64,
    pub max_gap: f64,
    pub points: [Point; HORIZON],
    pub t_last_ns: i64,
    pub seq: u64,
    pub track: u32,
    pub created_ns: i64,
}

impl WindowShm {
    const BLANK: Self = Self {
        site: Text::EMPTY,
        vehicle: Text::EMPTY,
        frame: Text::EMPTY,
        dt: 0.0,
        max_gap: 0.0,
        points: [[0.0; 3]; HORIZON],
        t_last_ns: 0,
        seq: 0,
        track: 0,
        created_ns: 0,
    };

    pub fn from_msg(w: &Window) -> Result<Self, LayoutError> {
        Ok(Self {
            site: Text::new("site", &w.site)?,
            vehicle: Text::new("vehicle", &w.vehicle)?,
            frame: Text::new("frame", &w.frame)?,
            dt: w.dt,
            max_gap: w.max_gap,
            points: w.points,
            t_last_ns: w.t_last_ns,
            seq: w.seq,
            track: w.track,
            created_ns: w.created_ns,
        })
    }

    pub fn to_msg(&self) -> Result<Window, LayoutError> {
        Ok(Window {
            site: self.site.get("site")?,
            vehicle: self.vehicle.get("vehicle")?,
            frame: self.frame.get("frame")?,
            dt: self.dt,
            max_gap: self.max_gap,
            points: self.points,
            t_last_ns: self.t_last_ns,
            seq: self.seq,
            track: self.track,
            created_ns: self.created_ns,
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("touchdown.prediction.v1")]
#[repr(C)]
pub struct PredictionShm {
    pub site: Text,
    pub vehicle: Text,
    pub frame: Text,
    pub model: Text,
    pub model_version: Text,
    pub window_seq: u64,
    pub t_last_ns: i64,
    pub dt: f64,
    pub points: [Point; HORIZON],
    /// How many of `samples` are used; `u32::MAX`: the prediction has none (JSON: absent).
    pub n_samples: u32,
    pub samples: [[Point; HORIZON]; MAX_SAMPLES],
    pub has_cov: bool,
    pub cov: [[f64; 9]; HORIZON],
    pub window_created_ns: i64,
    pub predicted_ns: i64,
}

impl PredictionShm {
    const BLANK: Self = Self {
        site: Text::EMPTY,
        vehicle: Text::EMPTY,
        frame: Text::EMPTY,
        model: Text::EMPTY,
        model_version: Text::EMPTY,
        window_seq: 0,
        t_last_ns: 0,
        dt: 0.0,
        points: [[0.0; 3]; HORIZON],
        n_samples: u32::MAX,
        samples: [[[0.0; 3]; HORIZON]; MAX_SAMPLES],
        has_cov: false,
        cov: [[0.0; 9]; HORIZON],
        window_created_ns: 0,
        predicted_ns: 0,
    };

    pub fn from_msg(p: &Prediction) -> Result<Self, LayoutError> {
        let mut samples = [[[0.0; 3]; HORIZON]; MAX_SAMPLES];
        let n_samples = match &p.samples {
            None => u32::MAX,
            Some(s) if s.len() > MAX_SAMPLES => {
                return Err(LayoutError::TooManySamples { n: s.len() });
            }
            Some(s) => {
                samples[..s.len()].copy_from_slice(s);
                s.len() as u32
            }
        };
        let mut cov = [[0.0; 9]; HORIZON];
        let has_cov = match &p.cov {
            Some(c) if c.len() == HORIZON => {
                cov.copy_from_slice(c);
                true
            }
            _ => false,
        };
        Ok(Self {
            site: Text::new("site", &p.site)?,
            vehicle: Text::new("vehicle", &p.vehicle)?,
            frame: Text::new("frame", &p.frame)?,
            model: Text::new("model", &p.model)?,
            model_version: Text::new("model_version", &p.model_version)?,
            window_seq: p.window_seq,
            t_last_ns: p.t_last_ns,
            dt: p.dt,
            points: p.points,
            n_samples,
            samples,
            has_cov,
            cov,
            window_created_ns: p.window_created_ns,
            predicted_ns: p.predicted_ns,
        })
    }

    pub fn to_msg(&self) -> Result<Prediction, LayoutError> {
        let samples = match self.n_samples {
            u32::MAX => None,
            n => Some(self.samples[..(n as usize).min(MAX_SAMPLES)].to_vec()),
        };
        Ok(Prediction {
            site: self.site.get("site")?,
            vehicle: self.vehicle.get("vehicle")?,
            frame: self.frame.get("frame")?,
            model: self.model.get("model")?,
            model_version: self.model_version.get("model_version")?,
            window_seq: self.window_seq,
            t_last_ns: self.t_last_ns,
            dt: self.dt,
            points: self.points,
            samples,
            cov: self.has_cov.then(|| self.cov.to_vec()),
            window_created_ns: self.window_created_ns,
            predicted_ns: self.predicted_ns,
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("touchdown.score.v1")]
#[repr(C)]
pub struct ScoreShm {
    pub site: Text,
    pub vehicle: Text,
    pub model: Text,
    pub scorer: Text,
    pub window_seq: u64,
    pub t_last_ns: i64,
    pub score: f64,
    pub window_created_ns: i64,
    pub scored_ns: i64,
}

impl ScoreShm {
    const BLANK: Self = Self {
        site: Text::EMPTY,
        vehicle: Text::EMPTY,
        model: Text::EMPTY,
        scorer: Text::EMPTY,
        window_seq: 0,
        t_last_ns: 0,
        score: 0.0,
        window_created_ns: 0,
        scored_ns: 0,
    };

    pub fn from_msg(s: &Score) -> Result<Self, LayoutError> {
        Ok(Self {
            site: Text::new("site", &s.site)?,
            vehicle: Text::new("vehicle", &s.vehicle)?,
            model: Text::new("model", &s.model)?,
            scorer: Text::new("scorer", &s.scorer)?,
            window_seq: s.window_seq,
            t_last_ns: s.t_last_ns,
            score: s.score,
            window_created_ns: s.window_created_ns,
            scored_ns: s.scored_ns,
        })
    }

    pub fn to_msg(&self) -> Result<Score, LayoutError> {
        Ok(Score {
            site: self.site.get("site")?,
            vehicle: self.vehicle.get("vehicle")?,
            model: self.model.get("model")?,
            scorer: self.scorer.get("scorer")?,
            window_seq: self.window_seq,
            t_last_ns: self.t_last_ns,
            score: self.score,
            window_created_ns: self.window_created_ns,
            scored_ns: self.scored_ns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A change of a struct changes its layout: caught here (and by iceoryx2, which matches
    /// type name, size and alignment when a process opens a service).
    #[test]
    fn layouts_are_what_the_other_processes_expect() {
        use std::mem::{align_of, offset_of, size_of};
        assert_eq!((size_of::<Text>(), align_of::<Text>()), (65, 1));
        assert_eq!(
            size_of::<PositionShm>(),
            4 * 65 + 4 + 8 * 3 + 4 + 1 + 3 + 24
        );
        assert_eq!(offset_of!(PositionShm, t_ns), 264);
        assert_eq!(align_of::<PositionShm>(), 8);
        assert_eq!(offset_of!(WindowShm, points), 3 * 65 + 5 + 16);
        assert_eq!(size_of::<WindowShm>(), 216 + 240 + 8 + 8 + 8 + 8);
        assert_eq!(
            offset_of!(PredictionShm, samples) - offset_of!(PredictionShm, n_samples),
            4 + 4
        );
        assert_eq!(size_of::<[[Point; HORIZON]; MAX_SAMPLES]>(), 64 * 240);
        assert_eq!(size_of::<ScoreShm>(), 4 * 65 + 4 + 5 * 8);
    }

    #[test]
    fn every_message_round_trips_and_limits_are_errors() {
        let p = Position {
            site: "s".into(),
            vehicle: "uas-7".into(),
            source: "mavlink".into(),
            frame: "site-enu".into(),
            t_ns: -5,
            recv_ns: 7,
            seq: 9,
            track: 2,
            end_of_track: true,
            x: 0.1,
            y: -2.0,
            z: 1e300,
        };
        assert_eq!(PositionShm::from_msg(&p).unwrap().to_msg().unwrap(), p);
        let w = Window {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            dt: 0.1,
            max_gap: 0.5,
            points: std::array::from_fn(|i| [i as f64, 2.0, 3.0]),
            t_last_ns: 900,
            seq: 3,
            track: 1,
            created_ns: 4,
        };
        assert_eq!(WindowShm::from_msg(&w).unwrap().to_msg().unwrap(), w);
        let pr = Prediction {
            site: "s".into(),
            vehicle: "v".into(),
            frame: "site-enu".into(),
            model: "gan".into(),
            model_version: "gan-demo".into(),
            window_seq: 3,
            t_last_ns: 900,
            dt: 0.1,
            points: [[1.0; 3]; HORIZON],
            samples: Some(vec![[[2.0; 3]; HORIZON]; 20]),
            cov: Some(vec![[0.5; 9]; HORIZON]),
            window_created_ns: 4,
            predicted_ns: 5,
        };
        assert_eq!(PredictionShm::from_msg(&pr).unwrap().to_msg().unwrap(), pr);
        let bare = Prediction {
            samples: None,
            cov: None,
            ..pr.clone()
        };
        assert_eq!(
            PredictionShm::from_msg(&bare).unwrap().to_msg().unwrap(),
            bare
        );
        let empty = Prediction {
            samples: Some(Vec::new()),
            ..pr.clone()
        };
        assert_eq!(
            PredictionShm::from_msg(&empty).unwrap().to_msg().unwrap(),
            empty
        );
        let too_many = Prediction {
            samples: Some(vec![[[0.0; 3]; HORIZON]; MAX_SAMPLES + 1]),
            ..pr
        };
        assert_eq!(
            PredictionShm::from_msg(&too_many).unwrap_err(),
            LayoutError::TooManySamples { n: 65 }
        );
        let s = Score {
            site: "s".into(),
            vehicle: "v".into(),
            model: "truth".into(),
            scorer: "gan-demo".into(),
            window_seq: 1,
            t_last_ns: 2,
            score: -1.5,
            window_created_ns: 3,
            scored_ns: 4,
        };
        assert_eq!(ScoreShm::from_msg(&s).unwrap().to_msg().unwrap(), s);
        let long = "x".repeat(65);
        assert!(matches!(
            Text::new("frame", &long),
            Err(LayoutError::TooLong { len: 65, .. })
        ));
    }
}
