//! The supervisor, fault by fault (the README's fault table): each fault is injected
//! into a running closed loop on the in-memory bus; the loop must stop the actuator
//! (omega_d = 0, quick stop, disable voltage), name the cause, refuse to enable until a
//! reset, and end disabled.

use std::time::Duration;

use sea_acceptance::harness::{Session, paper_law, patient};
use sea_canopen::bus::{Bus, BusError, Incoming, MemoryEndpoint};
use sea_canopen::cia402::State as DriveState;
use sea_canopen::emcy::Emcy;
use sea_canopen::frame::Frame;
use sea_driver::control_law::ControlLaw;
use sea_driver::control_loop::{LoopLaw, LoopOptions};
use sea_driver::telemetry::{Event, FaultCause, LoopCommand, LoopState};
use sea_rig::Rig;
use sea_synth::controller::DiscreteController;
use sea_synth::lti::{Domain, TransferFunction};
use vcan_sim::{BusFault, LeaveTo, NodeFault, NodeRole, SimConfig};

/// Patient heartbeat supervision, except where tested.
fn rig() -> Rig {
    patient(vcan_sim::rig())
}

fn lockstep() -> LoopOptions {
    LoopOptions {
        lockstep: true,
        ..LoopOptions::default()
    }
}

/// Runs until rendering, injects the fault, and checks the reaction.
fn reacts(
    rig: Rig,
    sim: SimConfig,
    opts: LoopOptions,
    inject: impl FnOnce(&Session),
    cause: FaultCause,
) {
    let laws = paper_law(&rig);
    reacts_with(rig, sim, opts, laws, |b| b, inject, cause)
}

fn reacts_with<B: Bus + 'static>(
    rig: Rig,
    sim: SimConfig,
    opts: LoopOptions,
    laws: Vec<LoopLaw>,
    wrap: impl FnOnce(MemoryEndpoint) -> B + Send + 'static,
    inject: impl FnOnce(&Session),
    cause: FaultCause,
) {
    let mut s = Session::start(rig, sim, opts, laws, wrap);
    assert_eq!(s.command(LoopCommand::Enable), None);
    s.wait_for("rendering", |x| {
        (x.state == LoopState::Running && x.t_s > 0.2) || x.state == LoopState::Fault
    });
    inject(&s);
    let fault = s.wait_event("the fault", |e| matches!(e, Event::Fault { .. }));
    assert!(
        matches!(fault, Event::Fault { cause: c, .. } if c == cause),
        "expected {cause:?}, got {fault:?}"
    );
    let stopped = s.wait_for("stopped", |x| {
        x.state == LoopState::Fault
            && x.omega_d == 0.0
            && matches!(
                DriveState::from_statusword(x.statusword),
                Some(
                    DriveState::SwitchOnDisabled | DriveState::Fault | DriveState::QuickStopActive
                )
            )
    });
    assert_eq!(stopped.omega_d, 0.0);
    assert!(
        s.command(LoopCommand::Enable).is_some(),
        "enable refused with a fault present"
    );
    let (events, summary) = s.finish();
    assert!(matches!(
        events.last(),
        Some(Event::Ended {
            drive: Some(DriveState::SwitchOnDisabled | DriveState::Fault),
            ..
        })
    ));
    assert_ne!(summary.drive_state, DriveState::OperationEnabled);
}

#[test]
fn missing_tpdos() {
    // Lockstep, with a short wait bound: a real-time run on a loaded host would see
    // missing TPDOs of its own before the injection.
    reacts(
        rig(),
        SimConfig::default(),
        LoopOptions {
            lockstep_wait: Duration::from_millis(500),
            ..lockstep()
        },
        |s| assert!(s.sim.inject(BusFault::DropBurst { cycles: 5 })),
        FaultCause::MissingTpdo { node: 1 },
    );
}

#[test]
fn a_heartbeat_timeout() {
    let rig = Rig {
        heartbeat_timeout_periods: 3,
        ..rig()
    };
    reacts(
        rig,
        SimConfig::default(),
        lockstep(),
        |s| {
            assert!(s.sim.inject(NodeFault::Heartbeat {
                node: NodeRole::Encoder,
                on: false
            }))
        },
        FaultCause::HeartbeatTimeout { node: 2 },
    );
}

#[test]
fn an_emcy() {
    reacts(
        rig(),
        SimConfig::default(),
        lockstep(),
        |s| {
            assert!(s.sim.inject(NodeFault::Emcy {
                node: NodeRole::Encoder,
                emcy: Emcy {
                    code: 0x5000,
                    register: 0x01,
                    vendor: [0; 5]
                }
            }))
        },
        FaultCause::Emcy {
            node: 2,
            code: 0x5000,
        },
    );
}

#[test]
fn the_drive_leaving_operation_enabled() {
    reacts(
        rig(),
        SimConfig::default(),
        lockstep(),
        |s| {
            assert!(s.sim.inject(NodeFault::LeaveOperation {
                to: LeaveTo::SwitchOnDisabled
            }))
        },
        FaultCause::DriveLeftOperation { statusword: 0x0240 },
    );
}

#[test]
fn an_encoder_glitch() {
    reacts(
        rig(),
        SimConfig::default(),
        lockstep(),
        |s| {
            assert!(s.sim.inject(NodeFault::Glitch {
                um: 5000,
                cycles: 1
            }))
        },
        FaultCause::EncoderStep { node: 2 },
    );
}

#[test]
fn the_handle_beyond_its_travel() {
    // A 4 rad swing is 29 mm at the handle: beyond the default 25 mm.
    reacts(
        rig(),
        SimConfig {
            motion: "sine:0.5:4.0".parse().unwrap(),
            ..SimConfig::default()
        },
        lockstep(),
        |_| {},
        FaultCause::TravelLimit,
    );
}

#[test]
fn the_spring_torque_beyond_its_range() {
    // The chirp loads the spring to ~0.03 Nm: beyond a 0.01 Nm limit.
    let mut rig = rig();
    rig.limits.max_abs_tau_h_nm = 0.01;
    reacts(
        rig,
        SimConfig::default(),
        lockstep(),
        |_| {},
        FaultCause::TorqueLimit,
    );
}

#[test]
fn a_non_finite_controller_state() {
    // A law that passes the load checks (coefficients within the limit, a finite
    // realization) but is wildly unstable: its pole at z = 1e23 multiplies the state by
    // 1e23 each cycle, so it overflows to infinity within some 15 cycles of running.
    let rig = rig();
    let d = Domain::Discrete { dt_s: rig.dt_s() };
    let k = DiscreteController::new(
        rig.rate_hz,
        1,
        TransferFunction::new(&[0.0], &[1.0], d).unwrap(),
        TransferFunction::new(&[1e23], &[1.0, -1e23], d).unwrap(),
    )
    .unwrap();
    let laws = vec![LoopLaw {
        law: ControlLaw::new(&k).unwrap(),
        zd_ratio: 0.6,
    }];
    reacts_with(
        rig,
        SimConfig::default(),
        lockstep(),
        laws,
        |b| b,
        |_| {},
        FaultCause::NonFinite,
    );
}

/// A bus that delivers a CAN error frame (class bits) once armed: what the kernel sends
/// on error-passive or bus-off, which neither vcan nor the in-memory bus can produce.
struct ErrorFrameBus {
    inner: MemoryEndpoint,
    after: u32,
    class: u32,
}

impl Bus for ErrorFrameBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        self.inner.send(frame)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Incoming>, BusError> {
        if self.after == 0 {
            self.after = u32::MAX;
            return Ok(Some(Incoming::Error(self.class)));
        }
        self.after = self.after.saturating_sub(1);
        self.inner.recv(timeout)
    }
    fn name(&self) -> &str {
        "error-frame-bus"
    }
}

#[test]
fn bus_off() {
    let rig = rig();
    let laws = paper_law(&rig);
    reacts_with(
        rig,
        SimConfig::default(),
        lockstep(),
        laws,
        |inner| ErrorFrameBus {
            inner,
            after: 3000,
            class: 0x40,
        },
        |_| {},
        FaultCause::ErrorFrame { class: 0x40 },
    );
}

/// A bus whose RPDO send stalls: every cycle overruns its period (a host or bus that
/// cannot keep up), which only real-time mode judges.
struct SlowSendBus {
    inner: MemoryEndpoint,
    cycles: u32,
}

impl Bus for SlowSendBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        if frame.id() == 0x201 {
            self.cycles += 1;
            if self.cycles > 400 {
                std::thread::sleep(Duration::from_millis(3));
            }
        }
        self.inner.send(frame)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Incoming>, BusError> {
        self.inner.recv(timeout)
    }
    fn name(&self) -> &str {
        "slow-send-bus"
    }
}

#[test]
fn a_streak_of_late_cycles() {
    // The drive's watchdogs are for a dead master, not this slow one: keep them out of
    // the way.
    let rig = Rig {
        drive_rpdo_timeout_ms: 2000,
        drive_heartbeat_consumer_ms: 2000,
        // Nor the simulated drive's vendor RPDO timeout (0x2000, 20 ms).
        drive_sdo: Vec::new(),
        // Keep TPDO supervision out of the way: this is about the loop's own timing.
        missing_tpdo_ms: u32::MAX,
        ..rig()
    };
    let laws = paper_law(&rig);
    reacts_with(
        rig,
        SimConfig::default(),
        LoopOptions::default(),
        laws,
        |inner| SlowSendBus { inner, cycles: 0 },
        |_| {},
        FaultCause::LateCycles,
    );
}
