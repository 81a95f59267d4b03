//! An operator's session against the simulator, command by command, on the in-memory
//! bus: enable, emergency stop, the refusals that follow, reset, a drive fault with its
//! EMCY, the CiA 402 fault reset, stop, controller switching, shutdown.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rtrb::{Consumer, Producer};
use sea_driver::bringup::{BringUpOptions, bring_up};
use sea_driver::bus::MemoryBus;
use sea_driver::canopen::cia402::State as DriveState;
use sea_driver::control_loop::{ControlLoop, LoopChannels, LoopCounters, LoopLaw, LoopOptions};
use sea_driver::controller_check::load_checked;
use sea_driver::rig::Rig;
use sea_driver::telemetry::{Event, FaultCause, LoopCommand, LoopState, Sample};
use vcan_sim::{Injection, SimConfig, Simulator};

struct Operator {
    samples: Consumer<Sample>,
    events: Consumer<Event>,
    commands: Producer<LoopCommand>,
    seen: Vec<Event>,
    last: Option<Sample>,
}

impl Operator {
    fn drain(&mut self) {
        while let Ok(s) = self.samples.pop() {
            self.last = Some(s);
        }
        while let Ok(e) = self.events.pop() {
            self.seen.push(e);
        }
    }

    /// Sends `cmd` and returns the loop's verdict on it.
    fn command(&mut self, cmd: LoopCommand) -> Option<&'static str> {
        let before = self.seen.len();
        self.commands.push(cmd).unwrap();
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            self.drain();
            if let Some(r) = self.seen[before..].iter().find_map(|e| match e {
                Event::Command {
                    command, refused, ..
                } if *command == cmd => Some(*refused),
                _ => None,
            }) {
                return r;
            }
            assert!(Instant::now() < deadline, "no answer to {cmd:?}");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn wait_for(&mut self, what: &str, pred: impl Fn(&Sample) -> bool) -> Sample {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            self.drain();
            if let Some(s) = self.last.filter(|s| pred(s)) {
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "timed out waiting for {what}: {:?}",
                self.last
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

fn drive_state(s: &Sample) -> Option<DriveState> {
    DriveState::from_statusword(s.statusword)
}

#[test]
fn an_operator_session_with_faults_and_resets() {
    // Heartbeats supervised with 3 s of patience: a loaded host stalls threads.
    let rig = Rig {
        heartbeat_timeout_periods: 30,
        ..Rig::default()
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../controllers");
    let laws: Vec<LoopLaw> = ["paper-hinf-0.6.toml", "tuned-order3-0.3.toml"]
        .iter()
        .map(|f| {
            let k = load_checked(&root.join(f), &rig, false).unwrap();
            LoopLaw {
                law: k.law,
                zd_ratio: k.controller.zd_ratio,
            }
        })
        .collect();
    let (mut driver_bus, sim_bus) = MemoryBus::pair();
    let sim = Simulator::new(Box::new(sim_bus), SimConfig::default()).unwrap();
    let inject = sim.handle();
    let stop = Arc::new(AtomicBool::new(false));
    let stop_sim = stop.clone();
    let sim = std::thread::spawn(move || sim.run(stop_sim));
    let (samples_tx, samples) = rtrb::RingBuffer::new(1 << 16);
    let (events_tx, events) = rtrb::RingBuffer::new(4096);
    let (commands, commands_rx) = rtrb::RingBuffer::new(16);
    let ch = LoopChannels {
        samples: samples_tx,
        events: events_tx,
        commands: commands_rx,
        counters: Arc::new(LoopCounters::default()),
    };
    // Lockstep paced at the rate: slow enough for this thread to follow the states.
    let opts = LoopOptions {
        lockstep: true,
        ..LoopOptions::default()
    };
    let control = std::thread::spawn(move || {
        bring_up(
            &mut driver_bus,
            &rig,
            &BringUpOptions {
                lockstep: true,
                ..BringUpOptions::default()
            },
            &mut |_| {},
            &mut |_| {},
        )
        .unwrap();
        let mut lp = ControlLoop::new(driver_bus, rig, opts, laws, ch);
        lp.run();
    });
    let mut op = Operator {
        samples,
        events,
        commands,
        seen: Vec::new(),
        last: None,
    };

    assert_eq!(op.command(LoopCommand::Enable), None);
    op.wait_for("running", |s| s.state == LoopState::Running);
    assert_eq!(
        op.command(LoopCommand::SetController(1)),
        Some("controllers switch only at rest: stop first")
    );

    // Emergency stop: quick stop at once; enabling is refused until a reset.
    assert_eq!(op.command(LoopCommand::EmergencyStop), None);
    let s = op.wait_for("quick stop", |s| {
        drive_state(s) == Some(DriveState::QuickStopActive)
    });
    assert_eq!((s.state, s.omega_d), (LoopState::QuickStop, 0.0));
    assert!(op.command(LoopCommand::Enable).is_some());
    assert_eq!(op.command(LoopCommand::Reset), None);
    op.wait_for("disabled", |s| {
        drive_state(s) == Some(DriveState::SwitchOnDisabled)
    });
    assert_eq!(op.command(LoopCommand::Enable), None);
    op.wait_for("running again", |s| s.state == LoopState::Running);

    // The drive faults by itself: the loop stops on its EMCY and stays stopped.
    assert!(inject.inject(Injection::DriveFault { code: 0x2310 }));
    let s = op.wait_for("drive fault", |s| drive_state(s) == Some(DriveState::Fault));
    assert_eq!((s.state, s.omega_d), (LoopState::Fault, 0.0));
    assert!(op.seen.iter().any(|e| matches!(
        e,
        Event::Fault {
            cause: FaultCause::Emcy {
                node: 1,
                code: 0x2310
            },
            ..
        }
    )));
    assert!(op.command(LoopCommand::Enable).is_some());
    // The reset clears the loop's fault and the drive's (fault reset, bit 7 edge).
    assert_eq!(op.command(LoopCommand::Reset), None);
    op.wait_for("drive reset", |s| {
        drive_state(s) == Some(DriveState::SwitchOnDisabled)
    });
    assert_eq!(op.command(LoopCommand::Enable), None);
    op.wait_for("running after the fault", |s| s.state == LoopState::Running);

    // Stop ramps to zero and holds; at rest the controller may change.
    assert_eq!(op.command(LoopCommand::Stop), None);
    let s = op.wait_for("holding", |s| s.state == LoopState::Holding);
    assert_eq!(s.omega_d, 0.0);
    assert_eq!(op.command(LoopCommand::SetController(1)), None);
    assert_eq!(
        op.command(LoopCommand::SetController(7)),
        Some("no loaded controller with that index")
    );
    assert_eq!(op.command(LoopCommand::Enable), None);
    let s = op.wait_for("running the second controller", |s| {
        s.state == LoopState::Running && s.controller == 1
    });
    assert!((s.tau_d + 0.3 * 0.0484 * s.phi_h).abs() < 1e-12);

    // Shutdown: ramp, quick stop, disable voltage, end.
    assert_eq!(op.command(LoopCommand::Shutdown), None);
    control.join().unwrap();
    op.drain();
    let end = op.seen.iter().find_map(|e| match e {
        Event::Ended { drive, .. } => Some(*drive),
        _ => None,
    });
    assert_eq!(end, Some(Some(DriveState::SwitchOnDisabled)));
    stop.store(true, Ordering::Relaxed);
    sim.join().unwrap().unwrap();
}
