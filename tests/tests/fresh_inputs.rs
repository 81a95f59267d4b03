//! The loop computes each cycle from the TPDOs that answer that cycle's SYNC, against
//! a hand-written standard drive on the in-memory bus: a peer that answers each SYNC
//! with process data naming the SYNC's number (motor position = SYNC count), and
//! nothing of the SYNC otherwise, as a CiA 402 drive does. The peer can answer twice
//! (a leftover in the queue at the next SYNC), late (after the deadline, before or
//! after the next SYNC) or not at all (the patience, a time).

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use sea_canopen::bus::{Bus, BusError, Incoming, MemoryBus, MemoryEndpoint};
use sea_canopen::cob;
use sea_canopen::frame::Frame;
use sea_canopen::pdo::{DriveTpdo1, DriveTpdo2, EncoderTpdo1};
use sea_driver::control_loop::{ControlLoop, LoopChannels, LoopLaw, LoopOptions, RingCapacity};
use sea_driver::controller_check::{Allow, load_checked};

/// The paper's printed controller fails on plants of the rig profile's family: run as a
/// study (`--allow-nonrobust`).
const STUDY: Allow = Allow {
    nonpassive: false,
    nonrobust: true,
};
use sea_driver::telemetry::{Event, FLAG_STALE, FLAGS_MISSING, FaultCause, LoopCommand, Sample};
use sea_rig::Rig;

/// What the peer does on the SYNC of a given number (the first is 1).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Answer {
    Once,
    /// The TPDOs, then the same again: the copy waits in the queue for the next cycle.
    Twice,
    /// The TPDOs this long after the SYNC.
    After(Duration),
    Silent,
}

/// Statusword of Switch on disabled: the loop stays Idle and a shutdown ends at once.
const SWITCH_ON_DISABLED: u16 = 0x0040;

fn answer(bus: &mut MemoryEndpoint, rig: &Rig, sync: u32) -> Result<(), BusError> {
    let k = sync as i32;
    bus.send(
        &DriveTpdo1 {
            statusword: SWITCH_ON_DISABLED,
            position_inc: k,
        }
        .frame(cob::tpdo1(rig.drive_id)),
    )?;
    bus.send(&DriveTpdo2 { velocity_rpm: k }.frame(cob::tpdo2(rig.drive_id)))?;
    bus.send(&EncoderTpdo1 { position_um: 0 }.frame(cob::tpdo1(rig.encoder_id)))
}

/// The driver's endpoint, holding each SYNC until the peer has answered the one
/// before: the peer's frames then have a definite place in the bus's order (all of a
/// SYNC's answers, copies included, before the next SYNC), whatever the threads'
/// timing.
struct Gated {
    inner: MemoryEndpoint,
    answered: Arc<AtomicU32>,
    syncs: u32,
}

impl Bus for Gated {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        if frame.id() == cob::SYNC {
            let t0 = Instant::now();
            while self.answered.load(Ordering::Acquire) < self.syncs
                && t0.elapsed() < Duration::from_secs(5)
            {
                std::thread::yield_now();
            }
            self.syncs += 1;
        }
        self.inner.send(frame)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Incoming>, BusError> {
        self.inner.recv(timeout)
    }
    fn set_receive_own(&mut self, on: bool) -> Result<bool, BusError> {
        self.inner.set_receive_own(on)
    }
    fn name(&self) -> &str {
        "gated"
    }
}

/// The peer: answers SYNCs as `plan` says until the loop's endpoint is gone; counts
/// the SYNCs it has answered in `answered`.
fn peer(mut bus: MemoryEndpoint, rig: Rig, plan: impl Fn(u32) -> Answer, answered: Arc<AtomicU32>) {
    let mut sync = 0u32;
    loop {
        match bus.recv(Duration::from_millis(100)) {
            Ok(Some(Incoming::Frame(f))) if f.id() == rig.sync_cob_id => {
                sync += 1;
                let r = match plan(sync) {
                    Answer::Once => answer(&mut bus, &rig, sync),
                    Answer::Twice => {
                        answer(&mut bus, &rig, sync).and_then(|()| answer(&mut bus, &rig, sync))
                    }
                    Answer::After(d) => {
                        std::thread::sleep(d);
                        answer(&mut bus, &rig, sync)
                    }
                    Answer::Silent => Ok(()),
                };
                if r.is_err() {
                    return;
                }
                answered.store(sync, Ordering::Release);
            }
            Ok(_) => {}
            Err(_) => return,
        }
    }
}

struct Run {
    samples: Vec<Sample>,
    events: Vec<Event>,
    stale_tpdos: u64,
}

/// Runs the loop (idle: the law is never stepped) against the peer for `cycles`
/// cycles, then shuts it down; with `gate`, through [`Gated`].
fn run(
    gate: bool,
    rig: Rig,
    opts: LoopOptions,
    cycles: u64,
    plan: impl Fn(u32) -> Answer + Send + 'static,
) -> Run {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../controllers/paper-hinf-0.6.toml");
    let k = load_checked(&path, &Rig::default(), STUDY).unwrap();
    let laws = vec![LoopLaw {
        law: k.law,
        zd_ratio: k.controller.zd_ratio,
    }];
    let (driver_bus, peer_bus) = MemoryBus::pair();
    let peer_rig = rig.clone();
    let answered = Arc::new(AtomicU32::new(0));
    let a = answered.clone();
    let peer = std::thread::spawn(move || peer(peer_bus, peer_rig, plan, a));
    let (ch, mut ends) = LoopChannels::new(RingCapacity::default());
    let control = std::thread::spawn(move || {
        if gate {
            let bus = Gated {
                inner: driver_bus,
                answered,
                syncs: 0,
            };
            ControlLoop::new(bus, rig, opts, laws, ch).run();
        } else {
            ControlLoop::new(driver_bus, rig, opts, laws, ch).run();
        }
    });
    let (mut samples, mut events) = (Vec::new(), Vec::new());
    let mut shutdown_sent = false;
    loop {
        while let Ok(s) = ends.samples.pop() {
            samples.push(s);
        }
        while let Ok(e) = ends.events.pop() {
            events.push(e);
        }
        if control.is_finished() {
            break;
        }
        if !shutdown_sent && samples.len() as u64 >= cycles {
            ends.commands.push(LoopCommand::Shutdown).unwrap();
            shutdown_sent = true;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    control.join().unwrap();
    while let Ok(s) = ends.samples.pop() {
        samples.push(s);
    }
    while let Ok(e) = ends.events.pop() {
        events.push(e);
    }
    peer.join().unwrap();
    Run {
        samples,
        events,
        stale_tpdos: ends.counters.stale_tpdos.load(Ordering::Relaxed),
    }
}

/// A rig whose heartbeat supervision stays out of the way (the peer sends none). The
/// real-time tests run at 5 Hz, below a rig file's 10 Hz floor (the struct is built
/// directly), for timing margins of 60-100 ms on a loaded host.
fn quiet_rig(rate_hz: f64, missing_tpdo_ms: u32) -> Rig {
    Rig {
        rate_hz,
        heartbeat_timeout_periods: 1_000_000,
        missing_tpdo_ms,
        ..Rig::default()
    }
}

fn faults(r: &Run) -> Vec<(u64, FaultCause)> {
    r.events
        .iter()
        .filter_map(|e| match e {
            Event::Fault { cycle, cause } => Some((*cycle, *cause)),
            _ => None,
        })
        .collect()
}

#[test]
fn a_leftover_tpdo_is_stale_and_each_cycle_uses_its_own_syncs_answer() {
    // Lockstep (no wall-clock deadline on a loaded host), every SYNC answered twice,
    // gated: at each SYNC a whole set of the previous cycle's TPDOs waits in the queue.
    // The loop before the fix took those and computed cycle k from SYNC k-1's data.
    let rig = quiet_rig(1000.0, 3);
    let opts = LoopOptions {
        lockstep: true,
        unpaced: true,
        ..LoopOptions::default()
    };
    let r = run(true, rig.clone(), opts, 200, |_| Answer::Twice);
    assert!(r.samples.len() >= 200, "{} samples", r.samples.len());
    for s in &r.samples {
        assert_eq!(s.flags & FLAGS_MISSING, 0, "cycle {}: missing", s.cycle);
        assert_eq!(
            s.phi_m,
            rig.phi_m_rad(s.cycle as i32),
            "cycle {} computed from another SYNC's position (flags {:#x})",
            s.cycle,
            s.flags
        );
        assert_eq!(
            s.flags & FLAG_STALE != 0,
            s.cycle > 1,
            "cycle {}: the previous cycle's copy is stale",
            s.cycle
        );
    }
    let n = r.samples.len() as u64;
    assert_eq!(r.stale_tpdos, 3 * (n - 1));
    assert!(faults(&r).is_empty(), "{:?}", faults(&r));
}

#[test]
fn a_late_answer_is_missing_in_its_cycle_and_stale_in_the_next() {
    // Real time at 5 Hz (200 ms periods) with the TPDOs due by 80 ms: SYNC 3 is
    // answered at 140 ms, after its deadline and before SYNC 4, with 60 ms of margin
    // either side for the host's stalls.
    let rig = quiet_rig(5.0, 10_000);
    let opts = LoopOptions {
        tpdo_deadline_fraction: 0.4,
        ..LoopOptions::default()
    };
    let r = run(false, rig.clone(), opts, 6, |k| {
        if k == 3 {
            Answer::After(Duration::from_millis(140))
        } else {
            Answer::Once
        }
    });
    let at = |c: u64| r.samples.iter().find(|s| s.cycle == c).unwrap();
    for c in [1, 2, 5, 6] {
        assert_eq!(at(c).flags & (FLAGS_MISSING | FLAG_STALE), 0, "cycle {c}");
    }
    assert_eq!(
        at(3).flags & FLAGS_MISSING,
        FLAGS_MISSING,
        "cycle 3: all three late"
    );
    assert_eq!(at(4).flags & (FLAGS_MISSING | FLAG_STALE), FLAG_STALE);
    assert_eq!(
        at(4).phi_m,
        rig.phi_m_rad(4),
        "cycle 4 uses SYNC 4's answer"
    );
    assert_eq!(r.stale_tpdos, 3);
    assert!(faults(&r).is_empty(), "{:?}", faults(&r));
}

#[test]
fn after_a_missed_cycle_the_newest_answer_wins() {
    // Real time at 5 Hz (200 ms periods, TPDOs due by 140 ms): the peer answers SYNC 3
    // 240 ms after it, so 40 ms after SYNC 4, and SYNC 4 right after that. Cycle 4's
    // first answer is SYNC 3's; having missed cycle 3, the loop takes answers until its
    // deadline and computes from SYNC 4's (before, it took SYNC 3's as cycle 4's).
    let rig = quiet_rig(5.0, 10_000);
    let r = run(false, rig.clone(), LoopOptions::default(), 6, |k| {
        if k == 3 {
            Answer::After(Duration::from_millis(240))
        } else {
            Answer::Once
        }
    });
    let at = |c: u64| r.samples.iter().find(|s| s.cycle == c).unwrap();
    assert_eq!(at(3).flags & FLAGS_MISSING, FLAGS_MISSING, "cycle 3: late");
    for c in [4, 5] {
        assert_eq!(at(c).flags & FLAGS_MISSING, 0, "cycle {c}");
        assert_eq!(
            at(c).phi_m,
            rig.phi_m_rad(c as i32),
            "cycle {c}: its own SYNC's"
        );
    }
    assert!(faults(&r).is_empty(), "{:?}", faults(&r));
}

#[test]
fn the_missing_tpdo_patience_is_a_time_in_real_time() {
    // 5 Hz, patience 600 ms, the peer silent from SYNC 3: the misses of cycles 3 and 4
    // span 400 ms, cycle 5's 600 ms: the fault comes at cycle 5 (100 ms of margin for
    // the SYNCs' jitter either way). As cycles at 1 kHz this would have been 600.
    let rig = quiet_rig(5.0, 600);
    let r = run(false, rig, LoopOptions::default(), 7, |k| {
        if k >= 3 { Answer::Silent } else { Answer::Once }
    });
    let f = faults(&r);
    assert_eq!(
        f.first(),
        Some(&(5, FaultCause::MissingTpdo { node: 1 })),
        "{f:?}"
    );
}

#[test]
fn in_lockstep_the_patience_counts_cycles_at_the_nominal_rate() {
    // 5 ms at 1 kHz: the fifth missed cycle, whatever the host's timing (each missed
    // cycle waits the whole lockstep bound, 20 ms here).
    let rig = quiet_rig(1000.0, 5);
    let opts = LoopOptions {
        lockstep: true,
        unpaced: true,
        lockstep_wait: Duration::from_millis(20),
        ..LoopOptions::default()
    };
    let r = run(false, rig, opts, 30, |k| {
        if k >= 10 {
            Answer::Silent
        } else {
            Answer::Once
        }
    });
    let f = faults(&r);
    assert_eq!(
        f.first(),
        Some(&(14, FaultCause::MissingTpdo { node: 1 })),
        "{f:?}"
    );
}
