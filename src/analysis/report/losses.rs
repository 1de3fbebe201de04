//! What a run lost, from sequence numbers alone: each producer numbers each vehicle's
//! messages from 0 (positions per source and vehicle, windows per vehicle), so inside a stream
//! a skipped number is a lost message.
//!
//! A restarted producer numbers from 0 again. Rows are taken in the order they were made
//! (the producer's own wall-clock stamp: `recv_ns` for positions, `created_ns` for windows), and
//! a number that does not go up starts a new run of that stream: the restart. A run that does
//! not start at 0 lost its first messages. What a stream lost after its last row cannot be seen
//! here (a sink that saw everything, or the source's own counters, tell that).

use std::collections::BTreeMap;

/// Losses of one table.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct SeqLosses {
    pub table: String,
    pub rows: usize,
    /// Streams (a source and vehicle, or a vehicle).
    pub streams: usize,
    /// Runs over all streams: a stream's producer restarted `runs - streams` times.
    pub runs: usize,
    /// Numbers skipped inside runs, and before the first row of runs that do not start at 0.
    pub missing: u64,
    /// Places where numbers were skipped.
    pub gaps: usize,
    /// Rows that repeat the one before, number and stamp (one message delivered twice).
    pub duplicates: usize,
}

/// Counts the losses of rows `(stream, made_ns, seq)`.
pub fn losses<K: Ord>(table: &str, rows: impl IntoIterator<Item = (K, i64, u64)>) -> SeqLosses {
    let mut by_stream: BTreeMap<K, Vec<(i64, u64)>> = BTreeMap::new();
    let mut out = SeqLosses {
        table: table.to_string(),
        ..SeqLosses::default()
    };
    for (k, made, seq) in rows {
        out.rows += 1;
        by_stream.entry(k).or_default().push((made, seq));
    }
    out.streams = by_stream.len();
    for rows in by_stream.values_mut() {
        rows.sort_unstable();
        let mut prev: Option<(i64, u64)> = None;
        for &(made, seq) in rows.iter() {
            match prev {
                Some(p) if (made, seq) == p => out.duplicates += 1,
                Some((_, p)) if seq > p => {
                    if seq > p + 1 {
                        out.missing += seq - p - 1;
                        out.gaps += 1;
                    }
                }
                // The first row, or the number did not go up: a (re)started producer (one killed
                // after its first message numbers 0 again, but made at another time).
                _ => {
                    out.runs += 1;
                    if seq > 0 {
                        out.missing += seq;
                        out.gaps += 1;
                    }
                }
            }
            prev = Some((made, seq));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_runs_and_duplicates_are_told_apart() {
        // Stream a: 0 1 _ _ 4 5 | restart: 0 1 1 (the same message twice) 2 ; stream b starts
        // late at 3; stream c's producer was killed after its first message and numbers 0 again.
        let rows = [
            ("a", 10, 0),
            ("a", 11, 1),
            ("a", 14, 4),
            ("a", 15, 5),
            ("a", 20, 0),
            ("a", 21, 1),
            ("a", 21, 1),
            ("a", 23, 2),
            ("b", 30, 3),
            ("b", 31, 4),
            ("c", 40, 0),
            ("c", 41, 0),
            ("c", 42, 1),
        ];
        // Shuffled input: order comes from the stamps, not from the file.
        let mut shuffled = rows.to_vec();
        shuffled.reverse();
        let l = losses("position", shuffled);
        assert_eq!(
            l,
            SeqLosses {
                table: "position".into(),
                rows: 13,
                streams: 3,
                runs: 5,
                missing: 2 + 3,
                gaps: 2,
                duplicates: 1,
            }
        );
        let none = losses("window", [("v", 1, 0u64), ("v", 2, 1)]);
        assert_eq!((none.missing, none.runs, none.gaps), (0, 1, 0));
    }
}
