//! `[bus] in_process`: the setting of [`super::in_process`], beside it as `shm_config` is
//! beside the iceoryx2 backend (the config section imports it; the backend does not).

use serde::{Deserialize, Serialize};

/// `[bus] in_process`: how links between components of one process travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InProcess {
    /// Straight into the consumer's queue, typed (the default).
    #[default]
    Direct,
    /// Through the process's zenoh session, as JSON (as between processes).
    Zenoh,
}
