//! When a stage that batches its work (gan, score, surprise) runs the batch: at `max_batch`
//! jobs, which the stage checks, or `max_wait` after the batch's first job, which this keeps.

use std::time::{Duration, Instant};

/// How long a stage with nothing batched waits for input before looking again.
const IDLE: Duration = Duration::from_secs(3600);

#[derive(Debug, Clone)]
pub struct BatchTimer {
    wait: Duration,
    first_at: Option<Instant>,
}

impl BatchTimer {
    pub fn new(max_wait_ms: f64) -> Self {
        Self {
            wait: Duration::from_secs_f64(max_wait_ms.max(0.0) / 1e3),
            first_at: None,
        }
    }

    /// What to receive until, given how many jobs are batched now: the batch's deadline, its
    /// clock started by the first call that sees it non-empty; an hour off when it is empty.
    pub fn deadline(&mut self, jobs: usize) -> Instant {
        if jobs == 0 {
            self.first_at = None;
            return Instant::now() + IDLE;
        }
        *self.first_at.get_or_insert_with(Instant::now) + self.wait
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_deadline_runs_from_the_first_job_and_restarts_after_a_flush() {
        let wait = Duration::from_millis(50);
        let mut t = BatchTimer::new(50.0);
        assert!(t.deadline(0) > Instant::now() + Duration::from_secs(60));
        let before = Instant::now();
        let first = t.deadline(1);
        assert!(first >= before + wait && first <= Instant::now() + wait);
        // More jobs do not move it.
        assert_eq!(t.deadline(7), first);
        // Flushed: the next batch gets its own clock.
        t.deadline(0);
        let after = Instant::now();
        assert!(t.deadline(1) >= after + wait);
    }
}
