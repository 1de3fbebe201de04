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
        Format::Markdown => markdown(r) + &losses_markdown(r) + &scores_markdown(r),
        Format::Csv => csv(r),
        Format::Json => json(r),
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
    s.push_str("Per-point displacement error (mean ± sample std over evaluated predictions, frame units):\n\n");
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
    // Enough decimals that the smallest mean error shows 2 significant digits (demo flights are
    // in metres with millimetre errors at the first point; the simulated sets are in the tens).
    let smallest = r
        .models
        .iter()
        .flat_map(|m| m.per_point.iter().map(|v| v.mean))
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold(f64::INFINITY, f64::min);
    let decimals = if smallest.is_finite() {
        (1.0 - smallest.log10().floor()).clamp(2.0, 6.0) as usize
    } else {
        3
    };
    s.push_str(&t.markdown(decimals));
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
            .chain([("ade".to_string(), m.ade), ("fde".to_string(), m.fde)]);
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
        "models": r.models,
        "losses": r.losses,
        "scores": r.scores.iter().map(|(m, v)| serde_json::json!({"scored": m, "score": v})).collect::<Vec<_>>(),
    });
    serde_json::to_string_pretty(&v).unwrap_or_default() + "\n"
}
