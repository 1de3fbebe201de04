//! The integration tests, in one test binary (each binary links zenoh, arrow and ONNX Runtime:
//! one link instead of ten on two cores). Modules are named as the test files were, so a
//! nextest filter names one as `test(/^multiprocess::/)`. `tests/onnx_missing_library.rs`
//! stays its own binary: it needs a process that has never loaded ONNX Runtime.

mod bad_input;
mod bench_hop;
mod bench_pipeline;
mod bus;
mod common;
mod conflict_pipeline;
mod demo_pipeline;
mod deploy_systemd;
mod deploy_vertiport;
mod doc_blocks;
mod faults;
mod gan_smoke;
mod gmr_models;
mod gmr_reference;
mod live_accuracy;
mod mavlink_live;
mod moved_binary;
mod multiprocess;
mod natnet_live;
mod onnx_runtime;
mod ops_behaviour;
mod peer_python;
mod shipped_models;
mod shm_recovery;
mod sink_crash;
mod slow_client;
mod startup_routes;
mod surprise_alerts;
