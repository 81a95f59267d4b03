//! What the loop uses for a position that did not answer this cycle's SYNC.
//!
//! A TPDO lost on the bus or late for its cycle's deadline leaves the loop with the
//! position of an earlier SYNC. Held, it is a step in the controller's input at the
//! next fresh cycle (two periods of motion at once) and a torque computed from
//! positions of different instants: the tuned controllers pass that step to the
//! command at their full high-frequency gain. With 2 % of the TPDOs lost at random
//! on the paper's chirp, holding made the 0.6 Ks controller's command change by 8.9
//! rad/s RMS a cycle and saturate (0.49 without losses; BENCHMARKS.md, "Lost
//! inputs"). So a missing position is extrapolated from its last two known values
//! at their rate, for at most [`MAX_PREDICTED_CYCLES`]; beyond, it is held (the
//! missing-TPDO patience ends the run soon after on a rig).

/// The most cycles a position is extrapolated over; a longer gap holds the value
/// reached. The rig's default missing-TPDO patience (3 ms) faults before this.
pub const MAX_PREDICTED_CYCLES: u64 = 4;

/// One position as the loop knows it: the newest value with the cycle whose SYNC it
/// answered, and the value before it with its cycle (for the rate).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PositionTrack {
    last: Option<(u64, f64)>,
    before: Option<(u64, f64)>,
}

impl PositionTrack {
    /// This cycle's answer (after its SYNC's echo), for the SYNC of `cycle`. A second
    /// one for the same cycle replaces the first: after a missed cycle the loop takes
    /// answers until its deadline, and the first may have been the previous SYNC's,
    /// late. One older than the newest known is ignored.
    pub fn observe(&mut self, cycle: u64, value: f64) {
        match self.last {
            Some((c, _)) if cycle < c => {}
            Some((c, _)) if cycle == c => self.last = Some((c, value)),
            _ => self.push(cycle, value),
        }
    }

    /// An answer that came before this cycle's SYNC's echo, taken as the SYNC of
    /// `cycle` before it: it fills that cycle if nothing is known of it, and never
    /// replaces a value (on vcan a node's answer can overtake the loop's own SYNC echo
    /// across CPUs, so a "stale" frame may be the current SYNC's, not the earlier one's).
    pub fn observe_stale(&mut self, cycle: u64, value: f64) {
        if self.last.is_none_or(|(c, _)| cycle > c) {
            self.push(cycle, value);
        }
    }

    fn push(&mut self, cycle: u64, value: f64) {
        self.before = self.last;
        self.last = Some((cycle, value));
    }

    /// The position at `cycle`: the newest value itself when it answered that cycle,
    /// else extrapolated at the rate between the two newest over at most
    /// [`MAX_PREDICTED_CYCLES`] (held when there is only one); `None` before any value.
    pub fn at(&self, cycle: u64) -> Option<f64> {
        let (c, v) = self.last?;
        let ahead = cycle.saturating_sub(c).min(MAX_PREDICTED_CYCLES);
        Some(match self.before {
            Some((b, w)) if ahead > 0 => v + (v - w) / (c - b) as f64 * ahead as f64,
            _ => v,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fresh_value_is_used_as_it_came() {
        let mut t = PositionTrack::default();
        assert_eq!(t.at(1), None);
        t.observe(1, 0.1);
        t.observe(2, 0.3);
        assert_eq!(t.at(2), Some(0.3));
        assert_eq!(t.at(3), Some(0.5));
    }

    #[test]
    fn a_missing_value_is_extrapolated_then_held() {
        let mut t = PositionTrack::default();
        t.observe(10, 1.0);
        t.observe(12, 2.0); // a cycle lost in between: 0.5 a cycle
        assert_eq!(t.at(13), Some(2.5));
        assert_eq!(t.at(14), Some(3.0));
        let held = 2.0 + 0.5 * MAX_PREDICTED_CYCLES as f64;
        assert_eq!(t.at(12 + MAX_PREDICTED_CYCLES), Some(held));
        assert_eq!(t.at(100), Some(held));
    }

    #[test]
    fn an_older_answer_after_a_newer_one_changes_nothing() {
        let mut t = PositionTrack::default();
        t.observe(5, 1.0);
        t.observe(6, 2.0);
        let before = t;
        t.observe(4, -7.0);
        assert_eq!(t, before);
        assert_eq!(t.at(7), Some(3.0));
    }

    #[test]
    fn a_stale_answer_fills_a_missed_cycle_and_replaces_nothing() {
        let mut t = PositionTrack::default();
        t.observe(5, 1.0);
        t.observe_stale(6, 2.0); // cycle 6 was missed: its late answer fills it
        assert_eq!(t.at(7), Some(3.0));
        t.observe(7, 3.0);
        t.observe_stale(7, 9.0); // already known: kept
        t.observe_stale(6, 9.0);
        assert_eq!(t.at(7), Some(3.0));
        assert_eq!(t.at(8), Some(4.0));
    }

    #[test]
    fn a_second_answer_for_the_same_cycle_replaces_the_first() {
        let mut t = PositionTrack::default();
        t.observe(5, 1.0);
        t.observe(6, 1.0); // the late answer to 5, taken as 6's ...
        t.observe(6, 2.0); // ... and 6's own, after it
        assert_eq!(t.at(6), Some(2.0));
        assert_eq!(t.at(7), Some(3.0));
    }
}
