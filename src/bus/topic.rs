//! Topics and the key expressions built from them: the only place keys are spelled.
//!
//! | what | key expression |
//! |---|---|
//! | a message about one vehicle, for the pipeline's own consumers | `touchdown/<site>/@pipe/<topic>/<vehicle>` |
//! | end of stream of one producer | `touchdown/<site>/@pipe/<topic>` (the topic's pipeline root) |
//! | a component's subscription to a topic | `touchdown/<site>/@pipe/<topic>/**` (matches the root too) |
//! | the same message and end of stream, for applications | `touchdown/<site>/<topic>/<vehicle>`, `touchdown/<site>/<topic>` |
//! | a component's liveliness token | `touchdown/<site>/health/<component>` |
//! | a component's counters, every second | `touchdown/<site>/stats/<component>` |
//! | a start-up probe of one producer | `touchdown/<site>/<topic>` (the root, encoding `touchdown.probe.v1`) |
//! | a consumer's answer to it | `touchdown/<site>/ready/<producer>/<consumer>` |
//! | a consumer's receipt of a producer's end of stream | `touchdown/<site>/done/<producer>/<consumer>` |
//! | a consumer's credit for more of a producer's messages | `touchdown/<site>/credit/<producer>/<consumer>` |
//!
//! `<topic>` is `position`, `window`, `prediction/<model>`, `score`, `error/<model>`, `alert` or
//! `accuracy` (whose "vehicle" chunk is the model: `touchdown/<site>/accuracy/<model>`). Keeping end-of-stream on the
//! topic's root means one subscription, and so one ordered queue, carries both the data and
//! the end of it.
//!
//! Two lanes, because zenoh's congestion control belongs to a publication, not to a
//! subscriber: on a blocking publication any subscriber, however slow, holds the publisher.
//! The pipeline's lane (`@pipe`) blocks and is credited: nothing the pipeline keeps is lost. The
//! applications' lane (the documented keys) drops when a client's link is full, so no client
//! can slow the site. `@pipe` is a verbatim chunk: no wildcard matches it, so an application's
//! `touchdown/<site>/**` never lands on the pipeline's lane.

use std::fmt;
use std::str::FromStr;

use crate::core::msg::{Kind, MsgError, validate_id};

/// Key prefix of everything touchdown publishes.
pub const PREFIX: &str = "touchdown";

/// The verbatim key chunk of the pipeline's own lane.
pub const PIPE: &str = "@pipe";

/// What a topic carries.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    Position,
    Window,
    Prediction {
        model: String,
    },
    Score,
    /// Each prediction of one model judged against what followed (stage `error`).
    Error {
        model: String,
    },
    /// Each model's accuracy over spans of the run (stage `accuracy`), keyed by model instead
    /// of vehicle: `touchdown/<site>/accuracy/<model>`.
    Accuracy,
    /// Surprise alerts (stage `surprise`): `touchdown/<site>/alert/<vehicle>`.
    Alert,
    /// Predicted losses of separation (stage `conflict`), keyed by the pair:
    /// `touchdown/<site>/conflict/<vehicle_a>/<vehicle_b>`.
    Conflict,
}

impl Topic {
    /// The kind of message it carries.
    pub fn message_kind(&self) -> Kind {
        match self {
            Topic::Position => Kind::Position,
            Topic::Window => Kind::Window,
            Topic::Prediction { .. } => Kind::Prediction,
            Topic::Score => Kind::Score,
            Topic::Error { .. } => Kind::PredictionError,
            Topic::Accuracy => Kind::Accuracy,
            Topic::Alert => Kind::Alert,
            Topic::Conflict => Kind::Conflict,
        }
    }

    /// The Parquet table its messages are sunk to.
    pub fn kind(&self) -> &'static str {
        self.message_kind().table()
    }

    /// Key of one vehicle's messages.
    pub fn key(&self, site: &str, vehicle: &str) -> String {
        format!("{PREFIX}/{site}/{self}/{vehicle}")
    }

    /// Root key, where end-of-stream is published.
    pub fn root(&self, site: &str) -> String {
        format!("{PREFIX}/{site}/{self}")
    }

    /// Subscription key expression covering every vehicle and the root.
    pub fn subscription(&self, site: &str) -> String {
        format!("{PREFIX}/{site}/{self}/**")
    }

    /// Vehicle id from a data key of this topic, `None` for the root (end of stream).
    pub fn vehicle_of<'k>(&self, site: &str, key: &'k str) -> Option<&'k str> {
        let root = self.root(site);
        key.strip_prefix(root.as_str())?.strip_prefix('/')
    }

    /// Key of one vehicle's messages on the pipeline's lane.
    pub fn pipe_key(&self, site: &str, vehicle: &str) -> String {
        format!("{PREFIX}/{site}/{PIPE}/{self}/{vehicle}")
    }

    /// Root key on the pipeline's lane: end of stream and start-up probes.
    pub fn pipe_root(&self, site: &str) -> String {
        format!("{PREFIX}/{site}/{PIPE}/{self}")
    }

    /// A component's subscription: every vehicle and the root, on the pipeline's lane.
    pub fn pipe_subscription(&self, site: &str) -> String {
        format!("{PREFIX}/{site}/{PIPE}/{self}/**")
    }

    /// Vehicle id from a pipeline-lane data key, `None` for its root.
    pub fn pipe_vehicle_of<'k>(&self, site: &str, key: &'k str) -> Option<&'k str> {
        let root = self.pipe_root(site);
        key.strip_prefix(root.as_str())?.strip_prefix('/')
    }
}

/// Liveliness token key of a component.
pub fn health_key(site: &str, component: &str) -> String {
    format!("{PREFIX}/{site}/health/{component}")
}

/// Key a component's stats snapshots are published on.
pub fn stats_key(site: &str, component: &str) -> String {
    format!("{PREFIX}/{site}/stats/{component}")
}

/// Key expression matching every component's stats on a site.
pub fn stats_all(site: &str) -> String {
    format!("{PREFIX}/{site}/stats/*")
}

/// Key expression matching every component's liveliness token on a site.
pub fn health_all(site: &str) -> String {
    format!("{PREFIX}/{site}/health/*")
}

/// Key a consumer answers a producer's start-up probe on.
pub fn ready_key(site: &str, producer: &str, consumer: &str) -> String {
    format!("{PREFIX}/{site}/ready/{producer}/{consumer}")
}

/// Key a consumer confirms on that it received `producer`'s end of stream (so everything before
/// it): the producer's process waits for these before it closes its session.
pub fn done_key(site: &str, producer: &str, consumer: &str) -> String {
    format!("{PREFIX}/{site}/done/{producer}/{consumer}")
}

/// Key expression matching every confirmation of `producer`'s end of stream.
pub fn done_all(site: &str, producer: &str) -> String {
    format!("{PREFIX}/{site}/done/{producer}/*")
}

/// Key a consumer grants `producer` credit on: how many of its messages it has taken so far.
pub fn credit_key(site: &str, producer: &str, consumer: &str) -> String {
    format!("{PREFIX}/{site}/credit/{producer}/{consumer}")
}

/// Key expression matching every consumer's credit for `producer`.
pub fn credit_all(site: &str, producer: &str) -> String {
    format!("{PREFIX}/{site}/credit/{producer}/*")
}

/// Where every answer to `producer`'s probes goes, as one channel (shared-memory backend).
pub fn ready_root(site: &str, producer: &str) -> String {
    format!("{PREFIX}/{site}/ready/{producer}")
}

/// Where every receipt of `producer`'s end of stream goes, as one channel (shared memory).
pub fn done_root(site: &str, producer: &str) -> String {
    format!("{PREFIX}/{site}/done/{producer}")
}

/// Where a site's stats snapshots go, as one channel (shared memory).
pub fn stats_root(site: &str) -> String {
    format!("{PREFIX}/{site}/stats")
}

/// Key expression matching every answer to `producer`'s probes.
pub fn ready_all(site: &str, producer: &str) -> String {
    format!("{PREFIX}/{site}/ready/{producer}/*")
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Topic::Prediction { model } => write!(f, "prediction/{model}"),
            Topic::Error { model } => write!(f, "error/{model}"),
            other => f.write_str(other.kind()),
        }
    }
}

impl FromStr for Topic {
    type Err = MsgError;

    fn from_str(s: &str) -> Result<Self, MsgError> {
        let bad = |why: &str| MsgError::InvalidId {
            what: "topic",
            id: s.to_string(),
            why: why.to_string(),
        };
        match s.split_once('/') {
            None if s == "position" => Ok(Topic::Position),
            None if s == "window" => Ok(Topic::Window),
            None if s == "score" => Ok(Topic::Score),
            None if s == "accuracy" => Ok(Topic::Accuracy),
            None if s == "alert" => Ok(Topic::Alert),
            None if s == "conflict" => Ok(Topic::Conflict),
            Some(("prediction", model)) => {
                validate_id("model", model)?;
                Ok(Topic::Prediction {
                    model: model.to_string(),
                })
            }
            Some(("error", model)) => {
                validate_id("model", model)?;
                Ok(Topic::Error {
                    model: model.to_string(),
                })
            }
            _ => Err(bad(
                "expected position, window, prediction/<model>, score, error/<model>, accuracy, alert or conflict",
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_documented_scheme() {
        let t: Topic = "prediction/cv".parse().unwrap();
        assert_eq!(t.key("pad1", "uas7"), "touchdown/pad1/prediction/cv/uas7");
        assert_eq!(t.root("pad1"), "touchdown/pad1/prediction/cv");
        assert_eq!(t.subscription("pad1"), "touchdown/pad1/prediction/cv/**");
        assert_eq!(
            t.vehicle_of("pad1", "touchdown/pad1/prediction/cv/uas7"),
            Some("uas7")
        );
        assert_eq!(t.vehicle_of("pad1", "touchdown/pad1/prediction/cv"), None);
        assert_eq!(Topic::Position.key("s", "v"), "touchdown/s/position/v");
        assert_eq!(
            t.pipe_key("pad1", "uas7"),
            "touchdown/pad1/@pipe/prediction/cv/uas7"
        );
        assert_eq!(t.pipe_root("pad1"), "touchdown/pad1/@pipe/prediction/cv");
        assert_eq!(
            t.pipe_subscription("pad1"),
            "touchdown/pad1/@pipe/prediction/cv/**"
        );
        assert_eq!(
            t.pipe_vehicle_of("pad1", "touchdown/pad1/@pipe/prediction/cv/uas7"),
            Some("uas7")
        );
        assert_eq!(
            t.pipe_vehicle_of("pad1", "touchdown/pad1/prediction/cv/uas7"),
            None
        );
        assert_eq!(
            t.pipe_vehicle_of("pad1", "touchdown/pad1/@pipe/prediction/cv"),
            None
        );
        assert_eq!(health_key("s", "win"), "touchdown/s/health/win");
        assert_eq!(stats_key("s", "win"), "touchdown/s/stats/win");
        assert_eq!(stats_all("s"), "touchdown/s/stats/*");
        assert_eq!(ready_key("s", "win", "gan"), "touchdown/s/ready/win/gan");
        assert_eq!(ready_all("s", "win"), "touchdown/s/ready/win/*");
        assert_eq!(done_key("s", "win", "gan"), "touchdown/s/done/win/gan");
        assert_eq!(done_all("s", "win"), "touchdown/s/done/win/*");
    }

    #[test]
    fn topic_names_are_checked() {
        for bad in [
            "",
            "positions",
            "prediction",
            "prediction/",
            "prediction/a/b",
            "window/x",
        ] {
            assert!(bad.parse::<Topic>().is_err(), "{bad:?} accepted");
        }
        assert_eq!("window".parse::<Topic>().unwrap(), Topic::Window);
        assert_eq!(
            "prediction/cv".parse::<Topic>().unwrap().to_string(),
            "prediction/cv"
        );
    }
}
