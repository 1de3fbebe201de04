//! Analysis: what an analyst runs on recorded data, apart from the runtime. Evaluation on
//! window files, labelled training sets, model fits and calibration, surprise-alert
//! measurement, perturbed flights, and the report from Parquet. They use the models
//! ([`crate::predict`]) and the formats, never a stage.

pub mod alerts;
pub mod calibrate;
pub mod eval;
pub mod fit_gmr;
pub mod labelled;
pub mod perturb;
pub mod report;
