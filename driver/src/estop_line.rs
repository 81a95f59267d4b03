//! The e-stop's own line to the control loop, beside the command ring: whoever reads an
//! `estop` from a client pulls it at once (an atomic request count: no queue, no lock,
//! nothing it could wait behind), and the loop acts on a new count in its next cycle,
//! before any queued command. What the loop did is kept in a short log of its last
//! [`LOG_TAKES`] takes, so that each request learns the cycle that acted on it.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::control_loop::LoopCounters;

/// Takes of the e-stop line the log keeps (a request older than that when its waiter
/// looks is told it was acted on, without the cycle).
pub const LOG_TAKES: usize = 64;

/// The requests, and the loop's last takes: the request count and the cycle of each.
/// One writer (the loop), any number of readers.
#[derive(Debug)]
pub struct EstopLog {
    /// Emergency stops asked so far.
    requests: AtomicU64,
    /// The request count acted on so far.
    done: AtomicU64,
    /// Takes so far; take `i` is in slot `i % LOG_TAKES`, written before `takes`.
    takes: AtomicU64,
    asked: [AtomicU64; LOG_TAKES],
    cycle: [AtomicU64; LOG_TAKES],
}

impl Default for EstopLog {
    fn default() -> Self {
        Self {
            requests: AtomicU64::new(0),
            done: AtomicU64::new(0),
            takes: AtomicU64::new(0),
            asked: std::array::from_fn(|_| AtomicU64::new(0)),
            cycle: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }
}

/// A handle on the line, for the clients' side and the loop's.
#[derive(Debug, Clone)]
pub struct EstopLine(Arc<LoopCounters>);

impl EstopLine {
    /// The line of these counters.
    pub fn new(counters: Arc<LoopCounters>) -> Self {
        Self(counters)
    }

    fn log(&self) -> &EstopLog {
        &self.0.estop
    }

    /// Asks for an emergency stop; returns the ticket [`done`](Self::done) looks for,
    /// and the loop's cycle count when it was asked.
    pub fn pull(&self) -> (u64, u64) {
        // The request first, then the cycle (SeqCst both, as the loop's cycle store and
        // its look at the requests): a cycle that missed the request began before it,
        // so the cycle read is at least that one, and the next cycle acts on it.
        let ticket = self.log().requests.fetch_add(1, Ordering::SeqCst) + 1;
        (ticket, self.cycle())
    }

    /// The loop's cycle count now.
    pub fn cycle(&self) -> u64 {
        self.0.cycles.load(Ordering::SeqCst)
    }

    /// The loop's side, once a cycle: whether an e-stop was pulled since it last looked
    /// (`seen`: the count it acted on); if so the take is logged with `cycle`, and the
    /// loop quick-stops in this cycle.
    pub fn take(&self, seen: &mut u64, cycle: u64) -> bool {
        let log = self.log();
        let asked = log.requests.load(Ordering::SeqCst);
        if asked == *seen {
            return false;
        }
        *seen = asked;
        let i = log.takes.load(Ordering::Relaxed);
        let slot = (i % LOG_TAKES as u64) as usize;
        log.asked[slot].store(asked, Ordering::Release);
        log.cycle[slot].store(cycle, Ordering::Release);
        log.takes.store(i + 1, Ordering::Release);
        log.done.store(asked, Ordering::Release);
        true
    }

    /// Once the loop has acted on `ticket`: `Some` with the cycle it did so in (`None`
    /// inside when that take has left the log).
    pub fn done(&self, ticket: u64) -> Option<Option<u64>> {
        let log = self.log();
        if log.done.load(Ordering::Acquire) < ticket {
            return None;
        }
        let takes = log.takes.load(Ordering::Acquire);
        let first = takes.saturating_sub(LOG_TAKES as u64 - 1);
        // The first take whose count covers the ticket is the one that acted on it; if
        // that is the oldest one kept, an older one may have.
        for j in first..takes {
            let slot = (j % LOG_TAKES as u64) as usize;
            if log.asked[slot].load(Ordering::Acquire) >= ticket {
                if j == first && j > 0 {
                    return Some(None);
                }
                let cycle = log.cycle[slot].load(Ordering::Acquire);
                // Valid unless the loop has since begun to write that slot again.
                let now = log.takes.load(Ordering::Acquire);
                return Some((now < j + LOG_TAKES as u64).then_some(cycle));
            }
        }
        Some(None)
    }

    /// The request count the loop has acted on.
    pub fn acted_on(&self) -> u64 {
        self.log().done.load(Ordering::Acquire)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_request_learns_the_cycle_that_acted_on_it() {
        let line = EstopLine::new(Arc::new(LoopCounters::default()));
        let mut seen = 0;
        assert!(!line.take(&mut seen, 1), "nothing asked");
        let (a, _) = line.pull();
        let (b, _) = line.pull();
        assert_eq!(line.done(a), None, "not acted on yet");
        assert!(line.take(&mut seen, 5), "two requests, one take");
        assert!(!line.take(&mut seen, 6));
        let (c, _) = line.pull();
        assert!(line.take(&mut seen, 9));
        assert_eq!(line.done(a), Some(Some(5)));
        assert_eq!(line.done(b), Some(Some(5)));
        assert_eq!(
            line.done(c),
            Some(Some(9)),
            "a later take does not rewrite an earlier one's cycle"
        );
        // Many takes later, the first has left the log.
        for cycle in 10..10 + LOG_TAKES as u64 {
            line.pull();
            line.take(&mut seen, cycle);
        }
        assert_eq!(line.done(a), Some(None));
        assert_eq!(line.acted_on(), 3 + LOG_TAKES as u64);
    }
}
