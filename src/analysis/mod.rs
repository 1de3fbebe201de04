//! Analysis: what an analyst runs on recorded data, apart from the runtime. Evaluation on
//! window files, labelled training sets, model fits and calibration, surprise-alert
//! measurement, perturbed flights, encounters with a known truth and the scoring of conflict
//! alerts, and the report from Parquet. They use the models ([`crate::predict`]) and the
//! formats; the one stage they drive is the conflict stage's state machine, re-run on recorded
//! predictions ([`conflict_eval`]), never a bus.

pub mod alerts;
pub mod calibrate;
pub mod conflict_eval;
pub mod encounter;
pub mod eval;
pub mod fit_gmr;
pub mod labelled;
pub mod perturb;
pub mod report;
