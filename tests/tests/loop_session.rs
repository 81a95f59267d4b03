//! An operator's session against the simulator, command by command, on the in-memory
//! bus: enable, emergency stop, the refusals that follow, reset, a drive fault with its
//! EMCY, the CiA 402 fault reset, stop, controller switching, shutdown.

use std::path::Path;

use sea_acceptance::harness::{Session, patient};
use sea_canopen::cia402::State as DriveState;
use sea_driver::control_loop::{LoopLaw, LoopOptions};
use sea_driver::controller_check::{Allow, load_checked};

/// The paper's printed controller fails on plants of the rig profile's family: run as a
/// study (`--allow-nonrobust`).
const STUDY: Allow = Allow {
    nonpassive: false,
    nonrobust: true,
};
use sea_driver::telemetry::{Event, FaultCause, LoopCommand, LoopState, Sample};
use vcan_sim::{NodeFault, SimConfig};

fn drive_state(s: &Sample) -> Option<DriveState> {
    DriveState::from_statusword(s.statusword)
}

#[test]
fn an_operator_session_with_faults_and_resets() {
    let rig = patient(vcan_sim::rig());
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../controllers");
    let laws: Vec<LoopLaw> = ["paper-hinf-0.6.toml", "tuned-order3-0.3.toml"]
        .iter()
        .map(|f| {
            let k = load_checked(&root.join(f), &rig, STUDY).unwrap();
            LoopLaw {
                law: k.law,
                zd_ratio: k.controller.zd_ratio,
            }
        })
        .collect();
    // Lockstep paced at the rate: slow enough for this thread to follow the states.
    let opts = LoopOptions {
        lockstep: true,
        ..LoopOptions::default()
    };
    let mut op = Session::start(rig, SimConfig::default(), opts, laws, |b| b);

    assert_eq!(op.command(LoopCommand::Enable), None);
    op.wait_for("running", |s| s.state == LoopState::Running);
    assert_eq!(
        op.command(LoopCommand::SetController(1)),
        Some("controllers switch only at rest: stop first")
    );

    // Emergency stop: quick stop at once; enabling is refused until a reset.
    assert_eq!(op.command(LoopCommand::EmergencyStop), None);
    // The drive ramps in Quick stop active, then (quick stop option 0x605A = 2, written
    // at start-up) goes to Switch on disabled by itself once at rest.
    let s = op.wait_for("quick stop", |s| {
        s.state == LoopState::QuickStop
            && matches!(
                drive_state(s),
                Some(DriveState::QuickStopActive | DriveState::SwitchOnDisabled)
            )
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
    assert!(op.sim.inject(NodeFault::DriveFault { code: 0x2310 }));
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
    let (events, _) = op.finish();
    let end = events.iter().find_map(|e| match e {
        Event::Ended { drive, .. } => Some(*drive),
        _ => None,
    });
    assert_eq!(end, Some(Some(DriveState::SwitchOnDisabled)));
}
