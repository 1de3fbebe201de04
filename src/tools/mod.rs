//! Operator tools that run beside a live site: the wiring monitor (`touchdown watch`) and the
//! MAVLink aircraft simulator (`touchdown mavsim`).

pub mod mavsim;
pub mod watch;
