//! `--plot FILE.png`: the errors against the horizon per model (the distance, and each axis as
//! the paper's figure shows them), and a few whole flights with each model's predictions at a
//! few moments of them, top view and height against time.
//!
//! What the figure shows is worked out first ([`error_panels`], [`HORIZON_TICKS`]) and then
//! drawn, so that a test can check it: axes that end just above the largest value, integer
//! horizon ticks, units in the labels, one legend entry per model.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use super::{AXES, Report};
use crate::core::msg::HORIZON;

static FONT: &[u8] = include_bytes!("../../../assets/DejaVuSans.ttf");

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
const OBSERVED: RGBColor = RGBColor(150, 150, 150);

/// Headroom above the largest value on an error axis.
const HEADROOM: f64 = 1.1;

/// The horizon's ticks: the steps ahead, 1 to 10, as integers.
pub const HORIZON_TICKS: [u32; HORIZON] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10];

/// A horizon tick's label: the step as an integer, and nothing between steps.
pub fn horizon_label(v: f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else {
        String::new()
    }
}

fn e(err: impl std::fmt::Display) -> String {
    err.to_string()
}

/// One error-against-horizon chart.
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorPanel {
    pub title: String,
    pub x_desc: String,
    pub y_desc: String,
    /// The error axis runs from 0 to this.
    pub y_max: f64,
    /// Per model, its name and its mean error at each point k = 1..10.
    pub series: Vec<(String, [f64; HORIZON])>,
    /// Whether this chart carries the legend (the first does, one entry per model).
    pub legend: bool,
}

/// The charts of errors against the horizon: the distance, then the mean absolute error on
/// each axis.
pub fn error_panels(r: &Report) -> Vec<ErrorPanel> {
    let x_desc = "steps ahead".to_string();
    let mut panels = vec![ErrorPanel {
        title: "displacement error".into(),
        x_desc: x_desc.clone(),
        y_desc: format!("mean error ({})", r.unit),
        y_max: 0.0,
        series: r
            .models
            .iter()
            .map(|m| {
                (
                    m.model.clone(),
                    std::array::from_fn(|k| m.per_point.get(k).map_or(f64::NAN, |v| v.mean)),
                )
            })
            .collect(),
        legend: true,
    }];
    for (a, axis) in AXES.iter().enumerate() {
        panels.push(ErrorPanel {
            title: format!("{axis} error"),
            x_desc: x_desc.clone(),
            y_desc: format!("mean |{axis} error| ({})", r.unit),
            y_max: 0.0,
            series: r
                .models
                .iter()
                .map(|m| {
                    let abs = m.per_axis.get(a).map(|e| &e.absolute);
                    (
                        m.model.clone(),
                        std::array::from_fn(|k| {
                            abs.and_then(|v| v.get(k)).map_or(f64::NAN, |v| v.mean)
                        }),
                    )
                })
                .collect(),
            legend: false,
        });
    }
    for p in &mut panels {
        let largest = p
            .series
            .iter()
            .flat_map(|s| s.1)
            .filter(|v| v.is_finite())
            .fold(0.0f64, f64::max);
        p.y_max = largest.max(1e-6) * HEADROOM;
    }
    panels
}

fn color(r: &Report, model: &str) -> RGBColor {
    let i = r.models.iter().position(|m| m.model == model).unwrap_or(0);
    COLORS[i % COLORS.len()]
}

fn draw_error(
    area: &DrawingArea<BitMapBackend, Shift>,
    r: &Report,
    p: &ErrorPanel,
) -> Result<(), String> {
    let mut c = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(0.5f64..HORIZON as f64 + 0.5, 0.0..p.y_max)
        .map_err(e)?;
    c.configure_mesh()
        .x_desc(&p.x_desc)
        .y_desc(&p.y_desc)
        .x_labels(HORIZON)
        .x_label_formatter(&|v| horizon_label(*v))
        .disable_x_mesh()
        .draw()
        .map_err(e)?;
    for (name, values) in &p.series {
        let col = color(r, name);
        let pts: Vec<(f64, f64)> = HORIZON_TICKS
            .iter()
            .zip(values)
            .filter(|(_, v)| v.is_finite())
            .map(|(k, v)| (f64::from(*k), *v))
            .collect();
        let series = c
            .draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))
            .map_err(e)?;
        if p.legend {
            series.label(name.as_str()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
            });
        }
        c.draw_series(pts.iter().map(|q| Circle::new(*q, 3, col.filled())))
            .map_err(e)?;
    }
    if p.legend {
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
    }
    Ok(())
}

/// The range of values, with a margin, never empty.
fn span(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    let pad = ((hi - lo) * 0.05).max(0.05);
    lo - pad..hi + pad
}

/// Top view (x, y) or height against time, of every example flight.
fn draw_flights(
    area: &DrawingArea<BitMapBackend, Shift>,
    r: &Report,
    top_view: bool,
) -> Result<(), String> {
    // (horizontal, vertical) of a point at a time.
    let at = |t: f64, p: &[f64; 3]| if top_view { (p[0], p[1]) } else { (t, p[2]) };
    let mut all = Vec::new();
    for ex in &r.examples {
        all.extend(ex.track.iter().map(|(t, p)| at(*t, p)));
        for m in &ex.moments {
            let future = m.truth.iter().chain(m.predicted.values().flatten());
            all.extend(
                future
                    .enumerate()
                    .map(|(i, p)| at(m.t_last + ((i % HORIZON) + 1) as f64 * m.dt, p)),
            );
        }
    }
    let (xs, ys) = (span(all.iter().map(|p| p.0)), span(all.iter().map(|p| p.1)));
    let (title, x_desc, y_desc) = if top_view {
        (
            "flights from above",
            format!("x, east ({})", r.unit),
            format!("y, north ({})", r.unit),
        )
    } else {
        (
            "height against time",
            "time since the flight's first position (s)".to_string(),
            format!("z, up ({})", r.unit),
        )
    };
    let mut c = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(xs, ys)
        .map_err(e)?;
    c.configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .draw()
        .map_err(e)?;
    let mut labelled = std::collections::BTreeSet::new();
    let mut legend = |label: &str| top_view && labelled.insert(label.to_string());
    for ex in &r.examples {
        let s = c
            .draw_series(LineSeries::new(
                ex.track.iter().map(|(t, p)| at(*t, p)),
                OBSERVED.stroke_width(2),
            ))
            .map_err(e)?;
        if legend("flown") {
            s.label("flown").legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], OBSERVED.stroke_width(2))
            });
        }
        for m in &ex.moments {
            let line = |pts: &[[f64; 3]; HORIZON]| -> Vec<(f64, f64)> {
                pts.iter()
                    .enumerate()
                    .map(|(k, p)| at(m.t_last + (k + 1) as f64 * m.dt, p))
                    .collect()
            };
            // Wide and underneath: the predictions drawn on it leave its edges showing.
            let s = c
                .draw_series(LineSeries::new(line(&m.truth), BLACK.stroke_width(5)))
                .map_err(e)?;
            if legend("what followed") {
                s.label("what followed").legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2))
                });
            }
            for (name, pred) in &m.predicted {
                let col = color(r, name);
                let pts = line(pred);
                let s = c
                    .draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))
                    .map_err(e)?;
                if legend(name) {
                    s.label(name.as_str()).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
                    });
                }
                c.draw_series(pts.iter().map(|q| Circle::new(*q, 2, col.filled())))
                    .map_err(e)?;
            }
        }
    }
    if top_view {
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
    }
    Ok(())
}

/// Draws the report's figures into a PNG.
pub fn plot(r: &Report, path: &Path) -> Result<(), String> {
    // Registering twice is harmless; the embedded font makes plots independent of system fonts.
    let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    let root = BitMapBackend::new(path, (1600, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (top, bottom) = root.split_vertically(440);
    let panels = error_panels(r);
    for (area, p) in top.split_evenly((1, panels.len())).iter().zip(&panels) {
        draw_error(area, r, p)?;
    }
    let (left, right) = bottom.split_horizontally(800);
    draw_flights(&left, r, true)?;
    draw_flights(&right, r, false)?;
    root.present().map_err(e)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::analysis::report::{AxisErrors, Example, ModelErrors, Moment};
    use crate::core::stats::MeanStd;

    fn model(name: &str, scale: f64) -> ModelErrors {
        let ms = |v: f64| MeanStd {
            mean: v,
            std: v / 2.0,
            n: 5,
        };
        let per_point: Vec<MeanStd> = (1..=HORIZON).map(|k| ms(scale * k as f64)).collect();
        ModelErrors {
            model: name.into(),
            predictions: 5,
            evaluated: 5,
            incomplete: 0,
            orphan: 0,
            unanswered: 0,
            errors: Vec::new(),
            diffs: Vec::new(),
            per_point: per_point.clone(),
            per_axis: AXES
                .iter()
                .enumerate()
                .map(|(a, axis)| AxisErrors {
                    axis,
                    signed: per_point
                        .iter()
                        .map(|v| ms(-v.mean / (a + 2) as f64))
                        .collect(),
                    absolute: per_point
                        .iter()
                        .map(|v| ms(v.mean / (a + 1) as f64))
                        .collect(),
                })
                .collect(),
            ade: ms(scale * 5.5),
            fde: ms(scale * 10.0),
        }
    }

    fn report() -> Report {
        let track: Vec<(f64, [f64; 3])> = (0..40)
            .map(|i| (i as f64 * 0.5, [i as f64, 2.0 * i as f64, 40.0 - i as f64]))
            .collect();
        Report {
            dir: "x".into(),
            positions: 40,
            windows: 20,
            models: vec![model("cv", 0.01), model("gan", 0.0067)],
            examples: vec![Example {
                vehicle: "v".into(),
                track,
                moments: vec![Moment {
                    t_last: 5.0,
                    dt: 0.5,
                    truth: std::array::from_fn(|k| [11.0 + k as f64, 22.0, 29.0]),
                    predicted: BTreeMap::from([
                        (
                            "cv".to_string(),
                            std::array::from_fn(|k| [11.0 + k as f64, 23.0, 29.0]),
                        ),
                        (
                            "gan".to_string(),
                            std::array::from_fn(|k| [11.0 + k as f64, 21.0, 29.0]),
                        ),
                    ]),
                }],
            }],
            unit: "m",
            scores: Vec::new(),
            losses: Vec::new(),
        }
    }

    /// What issue 15 found in the demo's plot, checked on the figure's own description: the
    /// error axis ran to 0.16 for a largest error of 0.067 (mean + std), the horizon's ticks
    /// read 1.0, 2.0, …, no unit, and no legend for the predicted lines.
    #[test]
    fn axes_end_near_the_largest_error_with_integer_ticks_units_and_a_legend() {
        let r = report();
        let panels = error_panels(&r);
        assert_eq!(panels.len(), 4, "distance, then x, y, z");
        for p in &panels {
            let largest = p.series.iter().flat_map(|s| s.1).fold(0.0, f64::max);
            assert!(largest > 0.0);
            assert!(
                p.y_max >= largest && p.y_max <= largest * 1.2,
                "{}: axis to {} for a largest value of {largest}",
                p.title,
                p.y_max
            );
            assert!(p.y_desc.ends_with("(m)"), "{}", p.y_desc);
        }
        assert!((panels[0].y_max - 0.1 * HEADROOM).abs() < 1e-12);
        let legends: Vec<Vec<&str>> = panels
            .iter()
            .filter(|p| p.legend)
            .map(|p| p.series.iter().map(|s| s.0.as_str()).collect())
            .collect();
        assert_eq!(legends, [["cv", "gan"]], "one legend, one entry per model");
        let ticks: Vec<String> = HORIZON_TICKS
            .iter()
            .map(|k| horizon_label(f64::from(*k)))
            .collect();
        assert_eq!(ticks, ["1", "2", "3", "4", "5", "6", "7", "8", "9", "10"]);
        assert_eq!(horizon_label(1.5), "", "no label between steps");

        let png = tempfile::tempdir().unwrap();
        let path = png.path().join("report.png");
        plot(&r, &path).unwrap();
        let img = std::fs::read(&path).unwrap();
        assert_eq!(&img[1..4], b"PNG");
    }
}
