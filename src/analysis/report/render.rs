//! Rendering reports and evaluation tables as markdown, CSV or JSON.

use std::fmt::Write;

use crate::core::msg::HORIZON;
use crate::core::stats::MeanStd;

use super::Report;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Markdown,
    Csv,
    Json,
}

/// A per-point table: one column per model, rows 1..10 then any extra rows (ADE, FDE).
pub struct Table<'a> {
    pub columns: Vec<(String, &'a [MeanStd])>,
    pub extra: Vec<(&'static str, Vec<MeanStd>)>,
}

impl Table<'_> {
    pub fn markdown(&self, precision: usize) -> String {
        let mut s = String::from("| point |");
        for (name, _) in &self.columns {
            let _ = write!(s, " {name} |");
        }
        s.push_str("\n|---|");
        s.push_str(&"---|".repeat(self.columns.len()));
        s.push('\n');
        for k in 0..HORIZON {
            let _ = write!(s, "| {} |", k + 1);
            for (_, v) in &self.columns {
                let _ = write!(s, " {:.precision$} |", v[k]);
            }
            s.push('\n');
        }
        for (label, vals) in &self.extra {
            let _ = write!(s, "| {label} |");
            for v in vals {
                let _ = write!(s, " {v:.precision$} |");
            }
            s.push('\n');
        }
        s
    }
}

pub fn render(r: &Report, format: Format) -> String {
    match format {
        Format::Markdown => {
            markdown(r) + &axes_markdown(r) + &losses_markdown(r) + &scores_markdown(r)
        }
        Format::Csv => csv(r),
        Format::Json => json(r),
    }
}

/// Enough decimals that the smallest mean error shows 2 significant digits (demo flights are
/// in metres with millimetre errors at the first point; the simulated sets are in the tens).
fn decimals(r: &Report) -> usize {
    let smallest = r
        .models
        .iter()
        .flat_map(|m| m.per_point.iter().map(|v| v.mean))
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold(f64::INFINITY, f64::min);
    if smallest.is_finite() {
        (1.0 - smallest.log10().floor()).clamp(2.0, 6.0) as usize
    } else {
        3
    }
}

fn markdown(r: &Report) -> String {
    let mut s = format!(
        "# touchdown report: {}\n\npositions: {}, windows: {}, models: {}\n\n",
        r.dir.display(),
        r.positions,
        r.windows,
        r.models.len()
    );
    let _ = write!(
        s,
        "Per-point displacement error (mean ± sample std over evaluated predictions, {}):\n\n",
        r.unit
    );
    let t = Table {
        columns: r
            .models
            .iter()
            .map(|m| (m.model.clone(), m.per_point.as_slice()))
            .collect(),
        extra: vec![
            ("ADE", r.models.iter().map(|m| m.ade).collect()),
            ("FDE", r.models.iter().map(|m| m.fde).collect()),
        ],
    };
    s.push_str(&t.markdown(decimals(r)));
    s.push_str("\n| count |");
    for m in &r.models {
        let _ = write!(s, " {} |", m.model);
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(r.models.len()));
    s.push('\n');
    type Count = fn(&super::ModelErrors) -> usize;
    let counts: [(&str, Count); 5] = [
        ("predictions", |m| m.predictions),
        ("evaluated", |m| m.evaluated),
        ("incomplete future", |m| m.incomplete),
        ("window missing", |m| m.orphan),
        ("windows unanswered", |m| m.unanswered),
    ];
    for (label, f) in counts {
        let _ = write!(s, "| {label} |");
        for m in &r.models {
            let _ = write!(s, " {} |", f(m));
        }
        s.push('\n');
    }
    s
}

/// Per axis, per point: mean signed and mean absolute error of each model, as the paper's
/// figure shows them (a signed mean away from 0 is a bias).
fn axes_markdown(r: &Report) -> String {
    let mut s = format!(
        "\nPer-axis error, prediction minus truth ({}): mean signed / mean absolute:\n",
        r.unit
    );
    let d = decimals(r);
    for (a, axis) in super::AXES.iter().enumerate() {
        let _ = write!(s, "\n| {axis}, point |");
        for m in &r.models {
            let _ = write!(s, " {} |", m.model);
        }
        s.push_str("\n|---|");
        s.push_str(&"---|".repeat(r.models.len()));
        s.push('\n');
        for k in 0..HORIZON {
            let _ = write!(s, "| {} |", k + 1);
            for m in &r.models {
                match m.per_axis.get(a) {
                    Some(e) => {
                        let _ = write!(
                            s,
                            " {:+.d$} / {:.d$} |",
                            e.signed[k].mean, e.absolute[k].mean
                        );
                    }
                    None => s.push_str(" - |"),
                }
            }
            s.push('\n');
        }
    }
    s
}

fn losses_markdown(r: &Report) -> String {
    let mut s = String::from(
        "\nLost, by sequence number (a run is one producer's numbering from 0; more runs than streams: a producer restarted):\n\n| table | rows | streams | runs | missing | gaps | duplicates |\n|---|---|---|---|---|---|---|\n",
    );
    for l in &r.losses {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            l.table, l.rows, l.streams, l.runs, l.missing, l.gaps, l.duplicates
        );
    }
    s
}

fn scores_markdown(r: &Report) -> String {
    if r.scores.is_empty() {
        return String::new();
    }
    let mut s = String::from(
        "\nDiscriminator score of observed + continuation (a logit, real scores high), mean ± sample std:\n\n| scored | n | score |\n|---|---|---|\n",
    );
    for (m, v) in &r.scores {
        let _ = writeln!(s, "| {m} | {} | {v:.2} |", v.n);
    }
    s.push_str(
        "\nFor scale, the paper's Table 2 (true vs fake): vertical 2.79±0.31 vs -9.7±0.43; \
         linear 2.99±0.77 vs -7.93±0.67; real 2.32±2.76 vs 0.21±0.86.\n",
    );
    s
}

fn csv(r: &Report) -> String {
    let mut s = String::from("model,metric,mean,std,n,predictions,evaluated,incomplete,orphan\n");
    for m in &r.models {
        let rows = m
            .per_point
            .iter()
            .enumerate()
            .map(|(k, v)| ((k + 1).to_string(), *v))
            .chain([("ade".to_string(), m.ade), ("fde".to_string(), m.fde)])
            .chain(m.per_axis.iter().flat_map(|a| {
                (0..HORIZON).flat_map(move |k| {
                    [
                        (format!("{}_signed_{}", a.axis, k + 1), a.signed[k]),
                        (format!("{}_abs_{}", a.axis, k + 1), a.absolute[k]),
                    ]
                })
            }));
        for (metric, v) in rows {
            let _ = writeln!(
                s,
                "{},{metric},{},{},{},{},{},{},{}",
                m.model, v.mean, v.std, v.n, m.predictions, m.evaluated, m.incomplete, m.orphan
            );
        }
    }
    s
}

fn json(r: &Report) -> String {
    let v = serde_json::json!({
        "dir": r.dir,
        "positions": r.positions,
        "windows": r.windows,
        "unit": r.unit,
        "models": r.models,
        "losses": r.losses,
        "scores": r.scores.iter().map(|(m, v)| serde_json::json!({"scored": m, "score": v})).collect::<Vec<_>>(),
    });
    serde_json::to_string_pretty(&v).unwrap_or_default() + "\n"
}
