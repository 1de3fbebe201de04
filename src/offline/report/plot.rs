//! `--plot FILE.png`: error against horizon per model, and a few predicted-vs-true tracks.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::FontStyle;

use super::Report;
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

fn e(err: impl std::fmt::Display) -> String {
    err.to_string()
}

/// Draws the report's figures into a PNG.
pub fn plot(r: &Report, path: &Path) -> Result<(), String> {
    // Registering twice is harmless; the embedded font makes plots independent of system fonts.
    let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    let root = BitMapBackend::new(path, (1400, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (left, right) = root.split_horizontally(700);

    let ymax = r
        .models
        .iter()
        .flat_map(|m| m.per_point.iter().map(|v| v.mean + v.std.max(0.0)))
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        .max(1e-6)
        * 1.1;
    let mut c = ChartBuilder::on(&left)
        .caption("displacement error against horizon", ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.5f64..HORIZON as f64 + 0.5, 0.0..ymax)
        .map_err(e)?;
    c.configure_mesh()
        .x_desc("point k (steps ahead)")
        .y_desc("mean error")
        .draw()
        .map_err(e)?;
    for (i, m) in r.models.iter().enumerate() {
        let col = COLORS[i % COLORS.len()];
        let pts: Vec<(f64, f64)> = m
            .per_point
            .iter()
            .enumerate()
            .map(|(k, v)| ((k + 1) as f64, v.mean))
            .collect();
        c.draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))
            .map_err(e)?
            .label(format!("{} (n={})", m.model, m.evaluated))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
        c.draw_series(pts.iter().map(|p| Circle::new(*p, 3, col.filled())))
            .map_err(e)?;
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;

    // Tracks, top-down (x, y), each example shifted to start at its last observed point.
    let mut pts_all = Vec::new();
    for ex in &r.examples {
        let o = ex.observed[HORIZON - 1];
        let rel = |p: &[f64; 3]| (p[0] - o[0], p[1] - o[1]);
        pts_all.extend(
            ex.observed
                .iter()
                .chain(&ex.truth)
                .chain(ex.predicted.values().flatten())
                .map(rel),
        );
    }
    let span = pts_all
        .iter()
        .fold(1e-6f64, |a, (x, y)| a.max(x.abs()).max(y.abs()))
        * 1.1;
    let mut c = ChartBuilder::on(&right)
        .caption(
            "observed (grey), true future (black), predicted",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(-span..span, -span..span)
        .map_err(e)?;
    c.configure_mesh()
        .x_desc("x - x_last")
        .y_desc("y - y_last")
        .draw()
        .map_err(e)?;
    let models: Vec<&String> = r.models.iter().map(|m| &m.model).collect();
    for ex in &r.examples {
        let o = ex.observed[HORIZON - 1];
        let rel = |p: &[f64; 3]| (p[0] - o[0], p[1] - o[1]);
        c.draw_series(LineSeries::new(
            ex.observed.iter().map(rel),
            RGBColor(150, 150, 150).stroke_width(2),
        ))
        .map_err(e)?;
        c.draw_series(LineSeries::new(
            std::iter::once(rel(&o)).chain(ex.truth.iter().map(rel)),
            BLACK.stroke_width(2),
        ))
        .map_err(e)?;
        for (name, pred) in &ex.predicted {
            let i = models.iter().position(|m| *m == name).unwrap_or(0);
            let col = COLORS[i % COLORS.len()];
            c.draw_series(LineSeries::new(
                std::iter::once(rel(&o)).chain(pred.iter().map(rel)),
                col.stroke_width(1),
            ))
            .map_err(e)?;
        }
    }
    root.present().map_err(e)?;
    Ok(())
}
