//! A quick stop ends at standstill (issue 12, part 3): after an emergency stop, a fault
//! or the end of a run the loop holds the controlword Quick stop while the drive ramps
//! down in Quick stop active, and sends Disable voltage only once the motor is at rest;
//! a drive that never comes to rest is powered off at the timeout and coasts.
//!
//! What is checked is what crosses the bus, recorded by a bus wrapper on the loop's side:
//! each cycle's statusword (TPDO1) and velocity actual (TPDO2) and the controlword the
//! loop answered with (RPDO1). The velocity a TPDO reports at a SYNC is the simulated
//! motor's at the instant the drive latched the previous cycle's RPDO1: the velocity at
//! which a Disable voltage removed the power is the next cycle's.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sea_acceptance::harness::{Session, paper_law, patient};
use sea_canopen::bus::{Bus, BusError, Incoming, MemoryEndpoint};
use sea_canopen::cia402::{Controlword, State as DriveState};
use sea_canopen::cob;
use sea_canopen::frame::Frame;
use sea_canopen::pdo::{DriveRpdo1, DriveTpdo1, DriveTpdo2};
use sea_driver::control_loop::LoopOptions;
use sea_driver::telemetry::{Event, FaultCause, LoopCommand, LoopState};
use sea_rig::Rig;
use vcan_sim::{Disturbance, SimConfig};

/// One cycle as seen on the bus.
#[derive(Debug, Clone, Copy, Default)]
struct BusCycle {
    statusword: u16,
    velocity_rpm: i32,
    controlword: u16,
}

impl BusCycle {
    fn drive(&self) -> Option<DriveState> {
        DriveState::from_statusword(self.statusword)
    }
}

/// What the tap shares with the test.
#[derive(Debug, Default)]
struct Tap {
    cycles: Mutex<Vec<BusCycle>>,
    /// The speed, motor rpm, at or above which (after `after_cycle`) the tap holds the
    /// loop at its next SYNC until released. 0: never.
    arm_rpm: AtomicU64,
    after_cycle: AtomicU64,
    /// Set by the tap when it holds the loop; cleared by the test to release it.
    holding: AtomicBool,
    /// When set, the tap hands the loop a bus-off error frame as it is released.
    error_frame: AtomicBool,
}

/// The loop's bus, recording every cycle, and able to hold the loop at a SYNC so that a
/// command (or a fault) lands on a chosen cycle.
struct TapBus {
    inner: MemoryEndpoint,
    tap: Arc<Tap>,
    drive_id: u8,
    sync_id: u16,
    current: BusCycle,
    pending_error: bool,
}

impl Bus for TapBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        if frame.id() == self.sync_id {
            let n = self.tap.cycles.lock().unwrap().len() as u64;
            let arm = self.tap.arm_rpm.load(Ordering::SeqCst);
            if arm > 0
                && n > self.tap.after_cycle.load(Ordering::SeqCst)
                && u64::from(self.current.velocity_rpm.unsigned_abs()) >= arm
            {
                self.tap.arm_rpm.store(0, Ordering::SeqCst);
                self.tap.holding.store(true, Ordering::SeqCst);
                let t0 = Instant::now();
                while self.tap.holding.load(Ordering::SeqCst) {
                    assert!(t0.elapsed() < Duration::from_secs(20), "never released");
                    std::thread::sleep(Duration::from_micros(200));
                }
                self.pending_error = self.tap.error_frame.load(Ordering::SeqCst);
            }
        } else if frame.id() == cob::rpdo1(self.drive_id) {
            let r = DriveRpdo1::decode(frame.data()).expect("an RPDO1");
            self.current.controlword = r.controlword;
            self.tap.cycles.lock().unwrap().push(self.current);
        }
        self.inner.send(frame)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Incoming>, BusError> {
        if std::mem::take(&mut self.pending_error) {
            return Ok(Some(Incoming::Error(0x40)));
        }
        let got = self.inner.recv(timeout)?;
        if let Some(Incoming::Frame(f)) = &got {
            if f.id() == cob::tpdo1(self.drive_id) {
                if let Some(p) = DriveTpdo1::decode(f.data()) {
                    self.current.statusword = p.statusword;
                }
            } else if f.id() == cob::tpdo2(self.drive_id)
                && let Some(p) = DriveTpdo2::decode(f.data())
            {
                self.current.velocity_rpm = p.velocity_rpm;
            }
        }
        Ok(got)
    }

    fn name(&self) -> &str {
        "tap"
    }
}

fn rig() -> Rig {
    patient(Rig::default())
}

/// Lockstep as fast as the simulator answers: the cycles, not the wall clock, count.
fn unpaced() -> LoopOptions {
    LoopOptions {
        lockstep: true,
        unpaced: true,
        ..LoopOptions::default()
    }
}

/// The session of a test, on the rig file's sensors (encoder noise, 1 mrad of
/// backlash): the drive's velocity 0x606C is the motor's, so a motor crossing the gap
/// at a reversal is not taken for standstill.
fn start(rig: &Rig, sim: SimConfig, opts: LoopOptions) -> (Session, Arc<Tap>) {
    let tap = Arc::new(Tap::default());
    let t = tap.clone();
    let (drive_id, sync_id) = (rig.drive_id, rig.sync_cob_id);
    let s = Session::start(rig.clone(), sim, opts, paper_law(rig), move |inner| {
        TapBus {
            inner,
            tap: t,
            drive_id,
            sync_id,
            current: BusCycle::default(),
            pending_error: false,
        }
    });
    (s, tap)
}

/// Waits until the tap holds the loop.
fn wait_held(tap: &Tap) {
    let t0 = Instant::now();
    while !tap.holding.load(Ordering::SeqCst) {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the speed never reached the arming level"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The stop as the bus shows it.
#[derive(Debug)]
struct Stop {
    /// Index of the first cycle answered with something else than Enable operation.
    start: usize,
    /// Index of the cycle whose TPDOs show the power off: the cycle after the first
    /// Disable voltage, or the first in Switch on disabled (the drive's own 0x605A
    /// transition), whichever comes first.
    off: usize,
    /// Whether the loop's Disable voltage (not the drive itself) removed the power.
    by_master: bool,
}

fn find_stop(cycles: &[BusCycle], from: usize) -> Stop {
    let start = (from..cycles.len())
        .find(|&k| cycles[k].controlword != Controlword::ENABLE_OPERATION)
        .expect("a stop");
    let disable = (start..cycles.len())
        .find(|&k| cycles[k].controlword == Controlword::DISABLE_VOLTAGE)
        .expect("a disable voltage");
    let own =
        (start..cycles.len()).find(|&k| cycles[k].drive() == Some(DriveState::SwitchOnDisabled));
    let (off, by_master) = match own {
        Some(k) if k <= disable + 1 => (k, k == disable + 1),
        _ => (disable + 1, true),
    };
    Stop {
        start,
        off,
        by_master,
    }
}

/// The stop's common checks: from its start to the power off, every controlword is
/// Quick stop (never Disable voltage in the middle of the ramp), and the drive was in
/// Quick stop active once it took the stop.
fn quick_stop_held_until(cycles: &[BusCycle], stop: &Stop) {
    let last_held = if stop.by_master {
        stop.off - 1
    } else {
        stop.off
    };
    for (k, c) in cycles.iter().enumerate().take(last_held).skip(stop.start) {
        assert_eq!(
            c.controlword,
            Controlword::QUICK_STOP,
            "cycle {k} of the stop (started {}): {c:?}",
            stop.start
        );
    }
    let entered = (stop.start..stop.off)
        .find(|&k| cycles[k].drive() == Some(DriveState::QuickStopActive))
        .expect("the drive in quick stop active");
    for (k, c) in cycles.iter().enumerate().take(stop.off).skip(entered) {
        assert_eq!(
            c.drive(),
            Some(DriveState::QuickStopActive),
            "cycle {k}: {c:?}"
        );
    }
}

fn rad_s(rig: &Rig, rpm: i32) -> f64 {
    rig.phi_m_rate_rad_s(f64::from(rpm)).abs()
}

/// Arms the tap at `rpm` after the chirp's 9th second (its last, 5.4 to 6 Hz), where
/// the motor is at its fastest, and waits until the loop is held there.
fn at_full_chirp_speed(tap: &Tap, rig: &Rig, rpm: u64) {
    tap.after_cycle
        .store((9.0 * rig.rate_hz) as u64, Ordering::SeqCst);
    tap.arm_rpm.store(rpm, Ordering::SeqCst);
    wait_held(tap);
}

/// The chirp's last second moves the motor at up to ~2,000 rpm (15 rad/s at the winch)
/// under the paper's 0.6 Ks controller: stop at 1,500 rpm or more.
const FULL_CHIRP_RPM: u64 = 1500;

#[test]
fn an_emergency_stop_at_full_chirp_speed_powers_off_only_at_standstill() {
    let rig = rig();
    let (mut s, tap) = start(&rig, SimConfig::default(), unpaced());
    assert_eq!(s.command(LoopCommand::Enable), None);
    at_full_chirp_speed(&tap, &rig, FULL_CHIRP_RPM);
    // The loop is held before its next SYNC: the stop lands on that very cycle.
    s.drain();
    let before = s.seen.len();
    s.push(LoopCommand::EmergencyStop);
    tap.holding.store(false, Ordering::SeqCst);
    assert_eq!(s.answer(LoopCommand::EmergencyStop, before), None);
    s.wait_for("the stop over", |x| {
        x.state == LoopState::QuickStop
            && DriveState::from_statusword(x.statusword) == Some(DriveState::SwitchOnDisabled)
    });
    let cycles = tap.cycles.lock().unwrap().clone();
    let stop = find_stop(&cycles, 9000);
    let v0 = cycles[stop.start].velocity_rpm;
    assert!(
        v0.unsigned_abs() >= FULL_CHIRP_RPM as u32,
        "stopped at {v0} rpm, not at speed"
    );
    quick_stop_held_until(&cycles, &stop);
    // At power off the motor is at rest: within the rig's standstill threshold.
    let v_off = cycles[stop.off].velocity_rpm;
    let q = rig.quick_stop;
    assert!(
        v_off.unsigned_abs() <= q.standstill_rpm,
        "power removed at {v_off} rpm ({} rad/s): {stop:?}",
        rad_s(&rig, v_off)
    );
    // ... having come down on the ramp: not within the first few cycles, and before the
    // timeout.
    let took = stop.off - stop.start;
    let timeout = (q.timeout_ms(f64::from(v0)) * rig.rate_hz / 1000.0).ceil() as usize;
    let ramp = (q.ramp_ms(f64::from(v0)) * rig.rate_hz / 1000.0).floor() as usize;
    assert!(
        took > ramp && took < timeout,
        "{took} cycles (ramp {ramp}, timeout {timeout})"
    );
    println!(
        "emergency stop at {v0} rpm ({:.1} rad/s): quick stop held {took} cycles, power off at {v_off} rpm by the {}",
        rad_s(&rig, v0),
        if stop.by_master {
            "loop"
        } else {
            "drive (0x605A)"
        }
    );
    // The motor stays at rest afterwards, and enabling still needs a reset.
    assert!(
        cycles[stop.off..]
            .iter()
            .all(|c| c.velocity_rpm.unsigned_abs() <= q.standstill_rpm)
    );
    assert!(s.command(LoopCommand::Enable).is_some());
    assert!(
        !s.seen.iter().any(
            |e| matches!(e, Event::Warning { what, .. } if what.contains("quick-stop timeout"))
        )
    );
    let (events, _) = s.finish();
    assert!(matches!(
        events.last(),
        Some(Event::Ended {
            drive: Some(DriveState::SwitchOnDisabled),
            ..
        })
    ));
}

#[test]
fn a_fault_at_full_chirp_speed_powers_off_only_at_standstill() {
    let rig = rig();
    let (mut s, tap) = start(&rig, SimConfig::default(), unpaced());
    assert_eq!(s.command(LoopCommand::Enable), None);
    tap.error_frame.store(true, Ordering::SeqCst);
    at_full_chirp_speed(&tap, &rig, FULL_CHIRP_RPM);
    tap.holding.store(false, Ordering::SeqCst);
    s.wait_event("the fault", |e| {
        matches!(
            e,
            Event::Fault {
                cause: FaultCause::ErrorFrame { class: 0x40 },
                ..
            }
        )
    });
    s.wait_for("the stop over", |x| {
        x.state == LoopState::Fault
            && DriveState::from_statusword(x.statusword) == Some(DriveState::SwitchOnDisabled)
    });
    let cycles = tap.cycles.lock().unwrap().clone();
    let stop = find_stop(&cycles, 9000);
    let v0 = cycles[stop.start].velocity_rpm;
    assert!(v0.unsigned_abs() >= FULL_CHIRP_RPM as u32, "{v0} rpm");
    quick_stop_held_until(&cycles, &stop);
    let v_off = cycles[stop.off].velocity_rpm;
    assert!(
        v_off.unsigned_abs() <= rig.quick_stop.standstill_rpm,
        "power removed at {v_off} rpm: {stop:?}"
    );
    println!(
        "fault at {v0} rpm: quick stop held {} cycles, power off at {v_off} rpm",
        stop.off - stop.start
    );
    let (events, _) = s.finish();
    assert!(matches!(events.last(), Some(Event::Ended { .. })));
}

#[test]
fn the_end_of_a_run_powers_off_only_at_standstill() {
    let rig = rig();
    let (mut s, tap) = start(&rig, SimConfig::default(), unpaced());
    assert_eq!(s.command(LoopCommand::Enable), None);
    s.wait_for("rendering", |x| {
        x.state == LoopState::Running && x.t_s > 1.0
    });
    let (events, _) = s.finish();
    let cycles = tap.cycles.lock().unwrap().clone();
    // Shutdown: omega_d ramps to zero with Enable operation, then the quick stop.
    let from = cycles
        .iter()
        .rposition(|c| c.controlword == Controlword::ENABLE_OPERATION)
        .unwrap();
    let stop = find_stop(&cycles, from);
    quick_stop_held_until(&cycles, &stop);
    let v_off = cycles[stop.off].velocity_rpm;
    assert!(
        v_off.unsigned_abs() <= rig.quick_stop.standstill_rpm,
        "{v_off} rpm"
    );
    assert!(events.iter().any(|e| matches!(
        e,
        Event::State {
            to: LoopState::Disabling,
            cause,
            ..
        } if cause.starts_with("quick stop at standstill") || cause.contains("power stage is off")
    )));
}

/// The ramp cut short: a drive whose velocity loop carries a disturbance of 3 rad/s never
/// comes to rest in Quick stop active (its ramp ends at the disturbance, not at zero), so
/// it never reports standstill. The loop holds the quick stop until the timeout derived
/// from 0x6085, then disables voltage with the motor still turning, and the simulated
/// motor coasts down on its friction: what the old one-cycle quick stop did at every stop.
#[test]
fn a_drive_that_never_comes_to_rest_is_powered_off_at_the_timeout_and_coasts() {
    let rig = rig();
    let sim = SimConfig {
        disturbance: Some(Disturbance::Step {
            at_s: 0.0,
            value_rad_s: 3.0,
        }),
        ..SimConfig::default()
    };
    let (mut s, tap) = start(&rig, sim, unpaced());
    assert_eq!(s.command(LoopCommand::Enable), None);
    s.wait_for("rendering", |x| {
        x.state == LoopState::Running && x.t_s > 1.0
    });
    assert_eq!(s.command(LoopCommand::EmergencyStop), None);
    s.wait_event(
        "the timeout",
        |e| matches!(e, Event::Warning { what, .. } if what.contains("quick-stop timeout")),
    );
    s.wait_for("disabled", |x| {
        DriveState::from_statusword(x.statusword) == Some(DriveState::SwitchOnDisabled)
    });
    // A few cycles of coasting on the bus.
    let n0 = tap.cycles.lock().unwrap().len();
    let t0 = Instant::now();
    while tap.cycles.lock().unwrap().len() < n0 + 50 {
        assert!(t0.elapsed() < Duration::from_secs(20));
        std::thread::sleep(Duration::from_millis(1));
    }
    let cycles = tap.cycles.lock().unwrap().clone();
    let stop = find_stop(&cycles, 1000);
    assert!(stop.by_master, "the loop removed the power: {stop:?}");
    quick_stop_held_until(&cycles, &stop);
    // Held for the whole timeout (the ramp's time at 0x6085 from the speed at the start,
    // the standstill time and the margin), within a cycle of rounding and of the speed
    // read at the start (the target or the velocity actual, whichever is larger).
    let q = rig.quick_stop;
    let took = stop.off - 1 - stop.start;
    let min = ((q.standstill_ms + q.timeout_margin_ms) as f64 * rig.rate_hz / 1000.0) as usize;
    let max = (q.timeout_ms(rig.motor_rpm(2.0 * rig.plant.omega_max_rad_s).into()) * rig.rate_hz
        / 1000.0)
        .ceil() as usize
        + 1;
    assert!(
        took >= min && took <= max,
        "held {took} cycles, not {min}..={max}"
    );
    // The power went off with the motor turning at the disturbance's 3 rad/s ...
    let v_off = cycles[stop.off].velocity_rpm;
    assert!(
        rad_s(&rig, v_off) > 2.5 && v_off.unsigned_abs() > 10 * q.standstill_rpm,
        "{v_off} rpm at power off"
    );
    // ... and it coasts: decaying in the same direction, not stopped at once.
    let v: Vec<f64> = cycles[stop.off..stop.off + 40]
        .iter()
        .map(|c| f64::from(c.velocity_rpm))
        .collect();
    assert!(
        v[..10]
            .iter()
            .all(|x| x * v[0] > 0.0 && x.abs() > f64::from(q.standstill_rpm)),
        "{v:?}"
    );
    assert!(v.windows(2).all(|w| w[1].abs() <= w[0].abs()), "{v:?}");
    assert!(v[39].abs() < 0.1 * v[0].abs(), "{v:?}");
    println!(
        "never at rest: quick stop held {took} cycles (timeout), power off at {v_off} rpm ({:.2} rad/s), {} rpm 5 ms later",
        rad_s(&rig, v_off),
        v[5]
    );
    s.finish();
}

/// The loop's own standstill rule, not the drive's: with a threshold of 150 rpm for
/// 2 ms (looser and shorter than the simulated drive's own halt window, 10 rpm for
/// 5 ms) the loop sees standstill first and disables voltage itself, after the velocity
/// actual has been within the threshold for the standstill time.
#[test]
fn the_loops_standstill_threshold_ends_the_hold() {
    let mut rig = rig();
    rig.quick_stop.standstill_rpm = 150;
    rig.quick_stop.standstill_ms = 2;
    let (mut s, tap) = start(&rig, SimConfig::default(), unpaced());
    assert_eq!(s.command(LoopCommand::Enable), None);
    at_full_chirp_speed(&tap, &rig, FULL_CHIRP_RPM);
    s.drain();
    let before = s.seen.len();
    s.push(LoopCommand::EmergencyStop);
    tap.holding.store(false, Ordering::SeqCst);
    assert_eq!(s.answer(LoopCommand::EmergencyStop, before), None);
    s.wait_for("disabled", |x| {
        DriveState::from_statusword(x.statusword) == Some(DriveState::SwitchOnDisabled)
    });
    let cycles = tap.cycles.lock().unwrap().clone();
    let stop = find_stop(&cycles, 9000);
    assert!(stop.by_master, "{stop:?}");
    quick_stop_held_until(&cycles, &stop);
    let disable = stop.off - 1;
    // The two cycles before the Disable voltage within 150 rpm, the one before not (the
    // loop disabled as soon as its rule held), and the power off within it too.
    for (k, c) in cycles
        .iter()
        .enumerate()
        .take(stop.off + 1)
        .skip(disable - 1)
    {
        assert!(c.velocity_rpm.unsigned_abs() <= 150, "cycle {k}: {c:?}");
    }
    assert!(
        cycles[disable - 2].velocity_rpm.unsigned_abs() > 150,
        "{:?}",
        &cycles[disable - 3..=stop.off]
    );
    println!(
        "loop's rule: power off at {} rpm after {} cycles",
        cycles[stop.off].velocity_rpm,
        stop.off - stop.start
    );
    s.finish();
}

/// A reset sent while the quick stop is still ramping does not cut it short: it is
/// accepted, and takes the loop to Idle (Disable voltage) only at standstill.
#[test]
fn a_reset_during_the_hold_waits_for_standstill() {
    let rig = rig();
    let (mut s, tap) = start(&rig, SimConfig::default(), unpaced());
    assert_eq!(s.command(LoopCommand::Enable), None);
    at_full_chirp_speed(&tap, &rig, FULL_CHIRP_RPM);
    s.drain();
    let before = s.seen.len();
    // Both land on the same cycle: the reset comes in the first cycle of the ramp.
    s.push(LoopCommand::EmergencyStop);
    s.push(LoopCommand::Reset);
    tap.holding.store(false, Ordering::SeqCst);
    assert_eq!(s.answer(LoopCommand::EmergencyStop, before), None);
    assert_eq!(s.answer(LoopCommand::Reset, before), None);
    s.wait_for("idle", |x| x.state == LoopState::Idle);
    let cycles = tap.cycles.lock().unwrap().clone();
    let stop = find_stop(&cycles, 9000);
    quick_stop_held_until(&cycles, &stop);
    assert!(stop.off - stop.start > 10, "{stop:?}");
    let v_off = cycles[stop.off].velocity_rpm;
    assert!(
        v_off.unsigned_abs() <= rig.quick_stop.standstill_rpm,
        "{v_off} rpm"
    );
    // The reset's Idle came with the end of the hold, not before.
    let idle_at = s
        .seen
        .iter()
        .find_map(|e| match e {
            Event::State {
                to: LoopState::Idle,
                cycle,
                ..
            } => Some(*cycle),
            _ => None,
        })
        .unwrap();
    let stop_at = s
        .seen
        .iter()
        .find_map(|e| match e {
            Event::State {
                to: LoopState::QuickStop,
                cycle,
                ..
            } => Some(*cycle),
            _ => None,
        })
        .unwrap();
    assert!(
        idle_at - stop_at >= (stop.off - 1 - stop.start) as u64,
        "idle at {idle_at}, stop at {stop_at}: {stop:?}"
    );
    // And the drive enables again from there.
    assert_eq!(s.command(LoopCommand::Enable), None);
    s.wait_for("running again", |x| x.state == LoopState::Running);
    s.finish();
}
