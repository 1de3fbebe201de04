//! The bottom layer: what everything else speaks in.

pub mod column;
pub mod future;
pub mod geodesy;
pub mod locate;
pub mod msg;
pub mod resample;
pub mod sampling;
pub mod stats;
pub mod surprise;
pub mod table;
pub mod trajectory;
pub mod wellclear;
