//! `touchdown bench hop` as a user runs it: for each transport (a real iceoryx2 service, real zenoh
//! sessions over TCP on loopback) a publisher process of its own sends a paced load, raw and
//! through touchdown's bus, and every message sent is received and timed.

use crate::common::touchdown_in;

#[test]
fn every_hop_sent_is_received_and_timed_on_both_transports_and_both_paths() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("hops.json");
    let said = touchdown_in(
        dir.path(),
        &[
            "bench",
            "hop",
            "--vehicles",
            "5",
            "--seconds",
            "0.5",
            "--json",
            &json.display().to_string(),
        ],
    );
    assert!(said.contains("median ÷ raw"), "{said}");
    let rows: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let rows = rows.as_array().unwrap();
    let mut seen = Vec::new();
    for r in rows {
        assert_eq!(r["sent"], 25, "5 vehicles x 10 Hz x 0.5 s: {r}");
        assert_eq!(r["received"], r["sent"], "{r}");
        let (median, p99, max) = (
            r["median_us"].as_f64().unwrap(),
            r["p99_us"].as_f64().unwrap(),
            r["max_us"].as_f64().unwrap(),
        );
        assert!(median > 0.0 && median <= p99 && p99 <= max, "{r}");
        seen.push(format!("{} {}", r["transport"], r["path"]));
    }
    seen.sort();
    assert_eq!(
        seen,
        [
            "\"iceoryx2\" \"raw\"",
            "\"iceoryx2\" \"touchdown\"",
            "\"zenoh\" \"raw\"",
            "\"zenoh\" \"touchdown\""
        ]
    );
}
