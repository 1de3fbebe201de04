//! What the predictor stages (`cv`, `gmr`, `gan`) share: the model name from the output topic,
//! the dt of the window stage feeding them, the dt check of a model at build, and the windows a
//! model cannot answer.

use std::path::Path;

use crate::bus::Topic;
use crate::component::BuildError;
use crate::msg::Window;
use crate::pipeline::{BuildCx, ComponentConfig};
use crate::stages::StageConfig;

/// The model name: the last chunk of the output topic `prediction/<model>`.
pub fn prediction_model(cx: &BuildCx) -> Result<String, BuildError> {
    match &cx.entry.output {
        Some(Topic::Prediction { model }) => Ok(model.clone()),
        _ => Err(BuildError::Invalid(format!(
            "{} needs output = \"prediction/<model>\"",
            cx.entry.type_name
        ))),
    }
}

/// Refuses a model without a fixed step, or with another dt than the window stage's.
pub fn check_dt(model: &Path, model_dt: Option<f64>, dt: f64) -> Result<(), BuildError> {
    match model_dt {
        None => Err(BuildError::Invalid(format!(
            "model {} was trained on windows without a fixed time step; it cannot run on live windows",
            model.display()
        ))),
        Some(m) if (m - dt).abs() > 1e-9 => Err(BuildError::Invalid(format!(
            "model {} has dt = {m} s but the window stage feeding this stage has dt = {dt} s",
            model.display()
        ))),
        Some(_) => Ok(()),
    }
}

/// The dt of the window stage(s) producing this stage's input.
pub fn window_dt(cx: &BuildCx) -> Result<f64, BuildError> {
    let input = cx
        .entry
        .inputs
        .first()
        .ok_or_else(|| BuildError::Invalid("no input".into()))?;
    let dts: Vec<f64> = cx
        .pipeline
        .components
        .iter()
        .filter(|e| e.output.as_ref() == Some(input))
        .filter_map(|e| match &e.config {
            ComponentConfig::Stage(StageConfig::Window(w)) => Some(w.dt),
            _ => None,
        })
        .collect();
    match dts.as_slice() {
        [dt, rest @ ..] if rest.iter().all(|d| d == dt) => Ok(*dt),
        [] => Err(BuildError::Invalid(format!(
            "no window stage produces {input}"
        ))),
        _ => Err(BuildError::Invalid(format!(
            "window stages producing {input} disagree on dt: {dts:?}"
        ))),
    }
}

/// Why a window cannot be answered by a model: (counter, detail).
pub fn refuse(w: &Window, dt: f64, frame: &str) -> Option<(&'static str, String)> {
    if !w.points.iter().flatten().all(|v| v.is_finite()) {
        return Some(("non_finite", format!("window {} of {}", w.seq, w.vehicle)));
    }
    if (w.dt - dt).abs() > 1e-9 {
        return Some((
            "dt_mismatch",
            format!("window dt {} s, model dt {dt} s", w.dt),
        ));
    }
    if w.frame != frame {
        return Some((
            "frame_mismatch",
            format!("window frame {:?}, model frame {frame:?}", w.frame),
        ));
    }
    None
}
