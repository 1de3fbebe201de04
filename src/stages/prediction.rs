//! What the prediction stages (`cv`, `gmr`, `gan`) share: the model name from the output topic,
//! the dt check of a model against the window stage feeding them, and the windows a model
//! cannot answer.

use std::path::Path;

use crate::bus::Topic;
use crate::component::{BuildCx, BuildError, UpstreamDt};
use crate::core::msg::Window;

/// The model name: the last chunk of the output topic `prediction/<model>`.
pub fn prediction_model(cx: &BuildCx) -> Result<String, BuildError> {
    match cx.output {
        Some(Topic::Prediction { model }) => Ok(model.clone()),
        _ => Err(BuildError::OutputNaming {
            type_name: cx.type_name.to_string(),
        }),
    }
}

/// The dt of the window stage(s) feeding this stage.
pub fn window_dt(cx: &BuildCx) -> Result<f64, BuildError> {
    // A prediction stage's one input is the window topic (the pipeline checks its type).
    let input = Topic::Window;
    match &cx.upstream_dt {
        UpstreamDt::Known(dt) => Ok(*dt),
        UpstreamDt::None => Err(BuildError::NoWindowStage { input }),
        UpstreamDt::Disagree(dts) => Err(BuildError::WindowStagesDisagree {
            input,
            dts: dts.clone(),
        }),
    }
}

/// Refuses a model without a fixed step, or with another dt than the window stage's.
pub fn check_dt(model: &Path, model_dt: Option<f64>, dt: f64) -> Result<(), BuildError> {
    match model_dt {
        None => Err(BuildError::NoFixedStep {
            model: model.to_path_buf(),
        }),
        Some(m) if (m - dt).abs() > 1e-9 => Err(BuildError::DtMismatch {
            model: model.to_path_buf(),
            model_dt: m,
            stage_dt: dt,
        }),
        Some(_) => Ok(()),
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
