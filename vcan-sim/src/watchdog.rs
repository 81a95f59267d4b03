//! The drive's own communication watchdogs, as real drives have them, so that a master
//! that dies mid-run cannot leave the motor running:
//!
//! - RPDO timeout: RPDO1's event timer 0x1400:05 (CiA 301: for an RPDO, the time within
//!   which the next one must come; UNSIGNED16, ms, default 0 = off), and the
//!   manufacturer object 0x2000:00 "RPDO timeout" (UNSIGNED16, rw, ms, default
//!   [`DEFAULT_RPDO_TIMEOUT_MS`](crate::dictionary::DEFAULT_RPDO_TIMEOUT_MS) = off), which
//!   only the simulator's rig file writes; the shorter of the two that are set counts. Armed by the first RPDO1 received in
//!   Operation enabled (so a slow start-up never trips it), disarmed when the drive
//!   leaves Operation enabled. It trips when no RPDO1 has arrived for the timeout on the
//!   wall clock (the primary check: a dead master sends no SYNC either), or, when the
//!   simulator is SYNC-locked, after `ceil(timeout * rate)` consecutive SYNC periods
//!   without an RPDO1 (so a master whose SYNCs run but whose loop stalled is caught at the
//!   same cycle every run, whatever the host timing). EMCY 0x8250.
//! - Consumer heartbeat, 0x1016:01 (CiA 301: node id << 16 | time ms, 0 = off). Armed by
//!   the first heartbeat (0x700 + node id) of the watched node after the entry was set;
//!   trips when the next one is later than the time; then waits for the heartbeat to
//!   come back before it is armed again. EMCY 0x8130.
//!
//! The wall-clock checks are made by the simulator only when its receive queue is empty
//! (see [`Watchdog::check`]): after a host stall the frames that did arrive in time are
//! taken first, so a slow guest does not fault a live master. The simulator's own
//! injected slowness (`slow`) is not counted either ([`Watchdog::postpone`]).
//!
//! What a trip does is the drive's business ([`crate::drive::DriveApp::connection_abort`]),
//! by its abort connection option code 0x6007 (CiA 402): 1 (the default) the fault
//! reaction (quick-stop ramp, then Fault), 2 disable voltage, 3 quick stop (ending as
//! 0x605A says), 0 nothing; always the EMCY. With the power stage off (not in Operation
//! enabled or Quick stop active) only the EMCY.

use std::time::{Duration, Instant};

use sea_canopen::cia402::State;
use sea_canopen::emcy::Emcy;
use sea_canopen::od;

#[cfg(test)]
use crate::dictionary::DEFAULT_RPDO_TIMEOUT_MS;
use crate::dictionary::Dictionary;

/// Which watchdog tripped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trip {
    /// No RPDO1 within 0x1400:05 / 0x2000:00.
    Rpdo,
    /// The heartbeat of the node in 0x1016:01 is late.
    Heartbeat,
}

impl Trip {
    /// The EMCY error code the drive sends (CiA 301 0x8250 RPDO timeout, 0x8130
    /// heartbeat error).
    pub fn emcy_code(self) -> u16 {
        match self {
            Self::Rpdo => Emcy::RPDO_TIMEOUT,
            Self::Heartbeat => Emcy::HEARTBEAT,
        }
    }
}

/// The consumer heartbeat entry 0x1016:01 decoded: the watched node and its time.
pub fn consumer_heartbeat(od: &Dictionary) -> Option<(u8, Duration)> {
    let v = od.get(od::CONSUMER_HEARTBEAT_1).unwrap_or(0) as u32;
    let (node, ms) = ((v >> 16) as u8, (v & 0xFFFF) as u64);
    (ms > 0 && (1..=127).contains(&node)).then(|| (node, Duration::from_millis(ms)))
}

/// The RPDO deadline: the shorter of RPDO1's event timer 0x1400:05 (CiA 301) and the
/// manufacturer object 0x2000:00, each 0 = off; `None` when both are off.
pub fn rpdo_timeout(od: &Dictionary) -> Option<Duration> {
    [od::RPDO1_EVENT_TIMER_MS, od::RPDO_TIMEOUT_MS]
        .into_iter()
        .map(|a| od.get(a).unwrap_or(0) as u64)
        .filter(|&ms| ms > 0)
        .min()
        .map(Duration::from_millis)
}

/// The state of both watchdogs.
#[derive(Debug, Clone, Default)]
pub struct Watchdog {
    /// When the last RPDO1 in Operation enabled came; `None`: not armed.
    last_rpdo: Option<Instant>,
    /// An RPDO1 arrived since the previous SYNC.
    rpdo_this_period: bool,
    /// SYNC periods in a row without an RPDO1 (armed only).
    periods_without_rpdo: u32,
    /// When the watched heartbeat last came; `None`: not seen since armed.
    last_heartbeat: Option<Instant>,
}

impl Watchdog {
    /// Both unarmed.
    pub fn new() -> Self {
        Self::default()
    }

    /// An RPDO1 arrived at `now` with the drive in `state`: arms the RPDO watchdog in
    /// Operation enabled and restarts it.
    pub fn on_rpdo(&mut self, now: Instant, state: State) {
        if state == State::OperationEnabled {
            self.last_rpdo = Some(now);
            self.rpdo_this_period = true;
            self.periods_without_rpdo = 0;
        }
    }

    /// A heartbeat (or boot-up) of node `node` arrived at `now`.
    pub fn on_heartbeat(&mut self, node: u8, now: Instant, od: &Dictionary) {
        if consumer_heartbeat(od).is_some_and(|(n, _)| n == node) {
            self.last_heartbeat = Some(now);
        }
    }

    /// 0x1016:01 was written or reset: the consumer waits for a first heartbeat again.
    pub fn reset_consumer(&mut self) {
        self.last_heartbeat = None;
    }

    /// A SYNC of a SYNC-locked drive in `state`, at `rate_hz`: counts the period that
    /// just ended. Call before the RPDO1 is latched.
    pub fn on_sync(&mut self, state: State, od: &Dictionary, rate_hz: f64) -> Option<Trip> {
        if state != State::OperationEnabled {
            self.disarm_rpdo();
            return None;
        }
        let timeout = rpdo_timeout(od)?;
        self.last_rpdo?;
        if std::mem::take(&mut self.rpdo_this_period) {
            self.periods_without_rpdo = 0;
            return None;
        }
        self.periods_without_rpdo += 1;
        let limit = (timeout.as_secs_f64() * rate_hz).ceil().max(1.0) as u32;
        (self.periods_without_rpdo >= limit).then(|| {
            self.disarm_rpdo();
            Trip::Rpdo
        })
    }

    /// The wall-clock checks at `now`, drive in `state`. At most one trip per call (the
    /// RPDO one first); a tripped watchdog is disarmed.
    pub fn check(&mut self, now: Instant, state: State, od: &Dictionary) -> Option<Trip> {
        if state != State::OperationEnabled {
            self.disarm_rpdo();
        }
        if let (Some(last), Some(t)) = (self.last_rpdo, rpdo_timeout(od))
            && now.saturating_duration_since(last) >= t
        {
            self.disarm_rpdo();
            return Some(Trip::Rpdo);
        }
        if let (Some(last), Some((_, t))) = (self.last_heartbeat, consumer_heartbeat(od))
            && now.saturating_duration_since(last) >= t
        {
            self.last_heartbeat = None;
            return Some(Trip::Heartbeat);
        }
        None
    }

    /// The earliest instant a wall-clock check can trip.
    pub fn deadline(&self, od: &Dictionary) -> Option<Instant> {
        let rpdo = self.last_rpdo.zip(rpdo_timeout(od)).map(|(l, t)| l + t);
        let hb = self
            .last_heartbeat
            .zip(consumer_heartbeat(od))
            .map(|(l, (_, t))| l + t);
        match (rpdo, hb) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Twice the timeouts after the last RPDO1 and heartbeat, the earlier: past it, a
    /// check is due even while frames keep arriving.
    pub fn late_deadline(&self, od: &Dictionary) -> Option<Instant> {
        let rpdo = self.last_rpdo.zip(rpdo_timeout(od)).map(|(l, t)| l + 2 * t);
        let hb = self
            .last_heartbeat
            .zip(consumer_heartbeat(od))
            .map(|(l, (_, t))| l + 2 * t);
        match (rpdo, hb) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// The simulator itself was busy for `d` (an injected `slow`): move both deadlines.
    pub fn postpone(&mut self, d: Duration) {
        for t in [&mut self.last_rpdo, &mut self.last_heartbeat]
            .into_iter()
            .flatten()
        {
            *t += d;
        }
    }

    /// Whether the RPDO watchdog is armed.
    pub fn rpdo_armed(&self) -> bool {
        self.last_rpdo.is_some()
    }

    fn disarm_rpdo(&mut self) {
        self.last_rpdo = None;
        self.rpdo_this_period = false;
        self.periods_without_rpdo = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sea_canopen::sdo::Value;
    use sea_rig::Rig;

    const OE: State = State::OperationEnabled;

    /// The drive's dictionary with RPDO1's event timer at 20 ms.
    fn od() -> Dictionary {
        let mut od = Dictionary::drive(&Rig::default());
        od.set(od::RPDO1_EVENT_TIMER_MS, 20);
        od
    }

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn the_rpdo_deadline_is_the_shorter_of_0x1400_05_and_0x2000() {
        let mut od = Dictionary::drive(&Rig::default());
        assert_eq!(
            od.read(od::RPDO_TIMEOUT_MS),
            Ok(Value::u16(DEFAULT_RPDO_TIMEOUT_MS))
        );
        assert_eq!(od.read(od::RPDO1_EVENT_TIMER_MS), Ok(Value::u16(0)));
        assert_eq!(rpdo_timeout(&od), None, "both off by default");
        od.set(od::RPDO_TIMEOUT_MS, 30);
        assert_eq!(rpdo_timeout(&od), Some(ms(30)), "the vendor object alone");
        od.set(od::RPDO1_EVENT_TIMER_MS, 20);
        assert_eq!(rpdo_timeout(&od), Some(ms(20)));
        od.set(od::RPDO_TIMEOUT_MS, 5);
        assert_eq!(rpdo_timeout(&od), Some(ms(5)));
        od.set(od::RPDO_TIMEOUT_MS, 0);
        assert_eq!(rpdo_timeout(&od), Some(ms(20)), "the event timer alone");
    }

    #[test]
    fn rpdo_watchdog_arms_in_operation_enabled_and_trips_on_the_wall_clock() {
        let od = od();
        let mut w = Watchdog::new();
        let t0 = Instant::now();
        w.on_rpdo(t0, State::SwitchedOn);
        assert!(!w.rpdo_armed(), "the enabling RPDO does not arm it");
        assert_eq!(w.check(t0 + ms(100), OE, &od), None);
        w.on_rpdo(t0, OE);
        assert_eq!(w.deadline(&od), Some(t0 + ms(20)));
        assert_eq!(w.check(t0 + ms(19), OE, &od), None);
        w.on_rpdo(t0 + ms(10), OE);
        assert_eq!(w.check(t0 + ms(29), OE, &od), None);
        assert_eq!(w.check(t0 + ms(30), OE, &od), Some(Trip::Rpdo));
        assert_eq!(w.check(t0 + ms(60), OE, &od), None, "disarmed once tripped");
        // Leaving Operation enabled disarms it.
        w.on_rpdo(t0, OE);
        assert_eq!(w.check(t0 + ms(100), State::SwitchOnDisabled, &od), None);
        assert!(!w.rpdo_armed());
    }

    #[test]
    fn rpdo_watchdog_counts_sync_periods_and_is_off_at_zero() {
        let mut od = od();
        let mut w = Watchdog::new();
        let t0 = Instant::now();
        w.on_rpdo(t0, OE);
        // 20 ms at 1 kHz: the 20th period in a row without RPDO trips.
        assert_eq!(w.on_sync(OE, &od, 1000.0), None, "the RPDO came");
        for k in 1..20 {
            assert_eq!(w.on_sync(OE, &od, 1000.0), None, "period {k}");
        }
        assert_eq!(w.on_sync(OE, &od, 1000.0), Some(Trip::Rpdo));
        // An RPDO in every period never trips; 2 kHz makes it 40 periods.
        w.on_rpdo(t0, OE);
        for _ in 0..100 {
            assert_eq!(w.on_sync(OE, &od, 2000.0), None);
            w.on_rpdo(t0, OE);
        }
        assert_eq!(w.on_sync(OE, &od, 2000.0), None, "the last RPDO's period");
        for _ in 1..40 {
            assert_eq!(w.on_sync(OE, &od, 2000.0), None);
        }
        assert_eq!(w.on_sync(OE, &od, 2000.0), Some(Trip::Rpdo));
        assert!(!w.rpdo_armed());
        od.set(od::RPDO1_EVENT_TIMER_MS, 0);
        w.on_rpdo(t0, OE);
        for _ in 0..1000 {
            assert_eq!(w.on_sync(OE, &od, 1000.0), None);
        }
        assert_eq!(w.check(t0 + Duration::from_secs(10), OE, &od), None);
    }

    #[test]
    fn consumer_heartbeat_arms_on_the_first_heartbeat_and_rearms_when_it_returns() {
        let mut od = od();
        let mut w = Watchdog::new();
        let t0 = Instant::now();
        w.on_heartbeat(0x7F, t0, &od);
        assert_eq!(w.deadline(&od), None, "0x1016:01 is 0: off");
        od.set(od::CONSUMER_HEARTBEAT_1, 0x007F_0064);
        assert_eq!(consumer_heartbeat(&od), Some((0x7F, ms(100))));
        assert_eq!(w.check(t0 + ms(500), OE, &od), None, "never seen");
        w.on_heartbeat(0x05, t0, &od);
        assert_eq!(w.deadline(&od), None, "another node");
        w.on_heartbeat(0x7F, t0, &od);
        assert_eq!(w.check(t0 + ms(99), OE, &od), None);
        assert_eq!(w.check(t0 + ms(100), OE, &od), Some(Trip::Heartbeat));
        assert_eq!(w.check(t0 + ms(300), OE, &od), None, "once per loss");
        w.on_heartbeat(0x7F, t0 + ms(400), &od);
        w.postpone(ms(50));
        assert_eq!(w.check(t0 + ms(549), OE, &od), None, "postponed");
        assert_eq!(
            w.check(t0 + ms(550), State::SwitchOnDisabled, &od),
            Some(Trip::Heartbeat),
            "in any state"
        );
        assert_eq!(Trip::Heartbeat.emcy_code(), 0x8130);
        assert_eq!(Trip::Rpdo.emcy_code(), 0x8250);
    }
}
