//! Live accuracy equals the report: the demo in one process (a real zenoh session, real ONNX
//! Runtime, real Parquet), its stages `error` and `accuracy` judging every prediction as the
//! future arrives; the last `since_start` figure of each model has the same counts as
//! `touchdown report` of the same run's Parquet, and every per-point mean within 1e-9.

use std::collections::BTreeMap;

use touchdown::analysis::report::compute;
use touchdown::core::msg::{Accuracy, HORIZON, Outcome, Prediction, PredictionError};
use touchdown::formats::message_tables::read_table;

use crate::common;

#[test]
fn live_figures_since_start_equal_the_report_of_the_same_run() {
    let out = tempfile::tempdir().unwrap();
    touchdown::runtime::run(&common::demo(out.path(), &[]), None).unwrap();
    let report = compute(out.path(), 0).unwrap();
    assert_eq!(report.models.len(), 3, "cv, gan, gmr");

    let figures: Vec<Accuracy> = read_table(out.path()).unwrap();
    let mut last: BTreeMap<&str, &Accuracy> = BTreeMap::new();
    for f in figures.iter().filter(|f| f.span == "since_start") {
        let e = last.entry(f.model.as_str()).or_insert(f);
        if f.at_ns >= e.at_ns {
            *e = f;
        }
    }
    let judged: Vec<PredictionError> = read_table(out.path()).unwrap();
    let predictions: Vec<Prediction> = read_table(out.path()).unwrap();
    for m in &report.models {
        let live = last
            .get(m.model.as_str())
            .unwrap_or_else(|| panic!("no live figure for {}", m.model));
        assert_eq!(
            (
                live.predictions,
                live.evaluated,
                live.incomplete,
                live.orphan
            ),
            (
                m.predictions as u64,
                m.evaluated as u64,
                m.incomplete as u64,
                m.orphan as u64
            ),
            "{}: live counts against the report's",
            m.model
        );
        assert!(m.evaluated > 1000, "{}: {} evaluated", m.model, m.evaluated);
        let per_point = live.per_point.expect("evaluated predictions");
        assert_eq!(m.per_point.len(), HORIZON);
        for (k, (live_k, report_k)) in per_point.iter().zip(&m.per_point).enumerate() {
            let diff = (live_k - report_k.mean).abs();
            assert!(
                diff <= 1e-9,
                "{} point {}: live {live_k} report {} (diff {diff:e})",
                m.model,
                k + 1,
                report_k.mean
            );
        }
        assert!(
            (live.ade.unwrap() - m.ade.mean).abs() <= 1e-9,
            "{} ADE",
            m.model
        );

        // The error table: each prediction judged once, with the outcome counts above.
        let rows: Vec<&PredictionError> = judged.iter().filter(|e| e.model == m.model).collect();
        let made = predictions.iter().filter(|p| p.model == m.model).count();
        assert_eq!(
            rows.len(),
            made,
            "{}: one judgement per prediction",
            m.model
        );
        let evaluated = rows
            .iter()
            .filter(|e| e.outcome == Outcome::Evaluated && e.errors.is_some())
            .count();
        assert_eq!(evaluated, m.evaluated, "{}", m.model);
        println!(
            "{}: {} predictions, {} evaluated, {} incomplete; live ADE {:.6} m = report {:.6} m",
            m.model,
            live.predictions,
            live.evaluated,
            live.incomplete,
            live.ade.unwrap(),
            m.ade.mean
        );
    }
}
