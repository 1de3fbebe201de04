//! Offline tools: evaluation on window files, labelled training sets, model fits, the report
//! from Parquet and the benchmarks. They use the models ([`crate::predict`]) and the formats,
//! never a stage.

pub mod alerts;
pub mod bench;
pub mod bench_bus;
pub mod bench_mavlink;
pub mod bench_slow_client;
pub mod bench_soak;
pub mod calibrate;
pub mod eval;
pub mod fit_gmr;
pub mod labelled;
pub mod mavsim;
pub mod perturb;
pub mod report;
pub mod watch;
