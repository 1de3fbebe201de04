//! Surprise alerts end to end, through the commands the README gives: a demo flight perturbed by
//! `touchdown flights perturb`, replayed through the demo pipeline (a real zenoh session, real
//! ONNX Runtime, the shipped `gan-demo` with its spread and surprise files), alerts read back
//! from Parquet; `touchdown alerts` and `touchdown fit spread` run as written.

use std::process::Command;

use touchdown::core::msg::{Alert, Window};
use touchdown::formats::flight_log::read_flights;
use touchdown::formats::message_tables::read_table;

use crate::common::{self, bin, root};

fn touchdown(args: &[&str]) -> String {
    let out = Command::new(bin())
        .args(args)
        .current_dir(root())
        .output()
        .expect("touchdown runs");
    assert!(
        out.status.success(),
        "touchdown {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// A gust 8 s into one flight: the first alert on that vehicle after it comes within 1 s of it,
/// from a window whose future the gust bent; on the flights as logged, alerts stay near the 1%
/// the references were set for.
#[test]
fn a_gust_on_a_replayed_flight_alerts_within_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let flights = dir.path().join("gust.parquet");
    let said = touchdown(&[
        "flights",
        "perturb",
        "--input",
        "data/demo/flights.parquet",
        "--flight",
        "manual_0",
        "--kind",
        "gust",
        "--at",
        "8",
        "--heading",
        "90",
        "--output",
        flights.to_str().unwrap(),
    ]);
    assert!(said.contains("manual_0 perturbed (gust)"), "{said}");
    let t0 = read_flights(&root().join("data/demo/flights.parquet"), &[])
        .unwrap()
        .flights
        .iter()
        .find(|f| f.id == "manual_0")
        .and_then(|f| f.samples.first().map(|s| s.0))
        .expect("manual_0");
    let at = t0 + 8.0;

    let out = dir.path().join("out");
    let replay = format!("replay.path=\"{}\"", flights.display());
    touchdown::runtime::run(&common::demo(&out, &[&replay]), None).unwrap();
    let alerts: Vec<Alert> = read_table(&out).unwrap();
    let windows: Vec<Window> = read_table(&out).unwrap();
    let ends = |a: &Alert| a.t_last_ns as f64 / 1e9 + 10.0 * a.dt;
    let first = alerts
        .iter()
        .filter(|a| a.vehicle == "manual_0" && ends(a) > at)
        .map(|a| ends(a) - at)
        .fold(f64::INFINITY, f64::min);
    assert!(first <= 1.0, "first alert {first:.2} s after the gust");
    for a in &alerts {
        assert_eq!((a.model.as_str(), a.score.as_str()), ("gan", "energy"));
        assert!(a.p_value < a.alpha && a.energy_p == a.p_value, "{a:?}");
    }
    // The other five flights, as logged: measured 0.9 % of windows (`touchdown alerts`).
    let normal = |v: &str| v != "manual_0";
    let n = windows.iter().filter(|w| normal(&w.vehicle)).count();
    let fired = alerts.iter().filter(|a| normal(&a.vehicle)).count();
    assert!(n > 1500, "{n} windows");
    assert!(
        (fired as f64) < 0.03 * n as f64,
        "{fired} alerts in {n} normal windows"
    );
}

/// `touchdown alerts` as the README gives it, on one demo flight: both scores reported, a jump
/// of the sensor alerted within 1 s every time by the energy score; a flight that made the
/// references is refused.
#[test]
fn alerts_measures_both_scores_as_the_readme_says() {
    let json = touchdown(&[
        "alerts",
        "--gan-model",
        "models/gan-demo",
        "--data",
        "data/demo/flights.parquet",
        "--flights",
        "automatic_0",
        "--kinds",
        "none,jump",
        "--per-flight",
        "4",
        "--format",
        "json",
    ]);
    let rows: Vec<serde_json::Value> = serde_json::from_str(&json).unwrap();
    let row = |measure: &str, kind: &str, score: &str| {
        rows.iter()
            .find(|r| r["measure"] == measure && r["kind"] == kind && r["score"] == score)
            .unwrap_or_else(|| panic!("no {measure} {kind} {score} in {json}"))
    };
    for score in ["energy", "discriminator"] {
        let fa = row("false_alarms", "none", score);
        assert!(fa["cases"].as_u64().unwrap() > 200, "{fa}");
        assert!(fa["rate"].as_f64().unwrap() < 0.05, "{fa}");
    }
    let jump = row("perturbations", "jump", "energy");
    assert_eq!(jump["cases"], 4);
    assert_eq!(jump["alerted"], 4, "{jump}");

    let refused = Command::new(bin())
        .args(["alerts", "--gan-model", "models/gan-demo", "--data"])
        .arg(root().join("../shared/data/real-raw/automatic.csv"))
        .args(["--flights", "automatic_13"])
        .current_dir(root())
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("made the references"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
}

/// `touchdown fit spread` on the demo's flights (three to fit, three to check, every 20th
/// window): each step's gain puts the fit flights' coverage at the stage's 20 samples at 90%
/// (split-conformal), and `--dry-run` leaves the model as it was.
#[test]
fn fit_spread_calibrates_the_fit_flights_and_reports_before_and_after() {
    let before = std::fs::read(root().join("models/gan-demo/spread.json")).unwrap();
    let md = touchdown(&[
        "fit",
        "spread",
        "--gan-model",
        "models/gan-demo",
        "--data",
        "data/demo/flights.parquet",
        "--fit-flights",
        "automatic_0,automatic_1,automatic_12",
        "--val-data",
        "data/demo/flights.parquet",
        "--val-flights",
        "manual_0,manual_11,manual_15",
        "--stride",
        "4",
        "--check-samples",
        "20",
        "--dry-run",
    ]);
    assert_eq!(
        std::fs::read(root().join("models/gan-demo/spread.json")).unwrap(),
        before
    );
    assert!(md.contains("Gains per step"), "{md}");
    let after = md
        .lines()
        .skip_while(|l| !l.starts_with("fit flights ("))
        .find(|l| l.starts_with("| after, K = 20"))
        .unwrap_or_else(|| panic!("{md}"));
    let cells: Vec<f64> = after
        .split('|')
        .skip(2)
        .filter_map(|c| c.trim().split('±').next()?.parse().ok())
        .collect();
    assert_eq!(cells.len(), 10, "{after}");
    for c in cells {
        assert!((0.88..=0.95).contains(&c), "{after}");
    }
    assert!(md.contains("cross-validated") && md.contains("validation flights ("));
}
