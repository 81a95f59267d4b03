//! Snapshot tests of the whole screen on ratatui's TestBackend: normal, fault,
//! disconnected, help, and the smallest supported terminal (80x24).

use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

use super::render;
use crate::app::App;
use crate::client::ClientEvent;
use crate::fixtures::{controller, hello, status};
use sea_driver::protocol::ServerMessage;
use sea_driver::telemetry::{Event, FaultCause, LoopState, Sample};

fn shipped_hello() -> ServerMessage {
    hello(vec![
        controller(
            "paper H-infinity, 3rd order, Zd = 0.6 Ks",
            0.6,
            0.574,
            0.016,
        ),
        controller("tuned order:3, Zd = 0 Ks", 0.0, 0.2, 0.054),
        controller("tuned order:3, Zd = 0.3 Ks", 0.3, 0.15, 0.029),
    ])
}

/// 12 s of a chirp-like motion at 1 kHz with a one-sample error spike at 9.5 s.
fn samples(state: LoopState, statusword: u16) -> Vec<Sample> {
    (0..12_000)
        .map(|k| {
            let t = k as f64 / 1000.0;
            let phase = std::f64::consts::TAU * (0.05 * t * t);
            let phi_h = 0.8 * phase.sin();
            let tau_d = -0.6 * 0.0484 * phi_h;
            let e = 0.002 * (phase * 1.3).cos() + if k == 9_500 { 0.006 } else { 0.0 };
            Sample {
                cycle: k,
                t_s: t,
                phi_h,
                phi_m: 0.0,
                tau_h: tau_d - e,
                tau_d,
                e,
                omega_d: 30.0 * (phase + 0.4).sin(),
                phi_m_rate: 0.0,
                statusword,
                state,
                controller: 0,
                flags: 0,
                late_us: 10.0,
                cycle_us: 40.0,
                compute_us: 2.0,
            }
        })
        .collect()
}

fn running() -> App {
    let mut a = App::new("demo", false);
    a.on_client(ClientEvent::Connected);
    a.on_message(shipped_hello());
    a.on_message(ServerMessage::Status(Box::new(status(
        LoopState::Running,
        "operation enabled",
        Vec::new(),
    ))));
    a.on_message(ServerMessage::Event {
        event: Event::State {
            cycle: 2000,
            from: LoopState::Enabling,
            to: LoopState::Running,
            cause: "drive enabled",
        },
        text: "t=2.000s loop Enabling -> Running (drive enabled)".into(),
    });
    a.on_message(ServerMessage::Samples {
        samples: samples(LoopState::Running, 0x0237),
    });
    a
}

fn faulted() -> App {
    let mut a = running();
    let fault = "t=11.999s FAULT: heartbeat of node 2 timed out; motor stopped".to_string();
    a.on_message(ServerMessage::Event {
        event: Event::Fault {
            cycle: 11_999,
            cause: FaultCause::HeartbeatTimeout { node: 2 },
        },
        text: fault.clone(),
    });
    let mut s = samples(LoopState::Fault, 0x0008);
    for x in &mut s {
        x.t_s += 12.0;
        x.cycle += 12_000;
        x.omega_d = 0.0;
    }
    a.on_message(ServerMessage::Samples {
        samples: s[..200].to_vec(),
    });
    a.on_message(ServerMessage::Status(Box::new(status(
        LoopState::Fault,
        "fault",
        vec![fault],
    ))));
    a
}

fn draw(app: &App, w: u16, h: u16) -> Terminal<TestBackend> {
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    t.draw(|f| render(f, app)).unwrap();
    t
}

fn text(t: &Terminal<TestBackend>) -> String {
    t.backend().to_string()
}

#[test]
fn normal() {
    let t = draw(&running(), 120, 36);
    let s = text(&t);
    for label in [
        "tau_h",
        "tau_d",
        "omega_d",
        "phi_h",
        "[Nm]",
        "[rad/s]",
        "[rad]",
        "sat ±44",
        "RUNNING",
        "operation enabled",
        "passive@1000Hz yes",
        "bus 47.5%",
        "max|e| 0.00770",
        "t=11.999s",
        "● ON run.csv 9000 rec",
        "Faults (0)",
    ] {
        assert!(s.contains(label), "missing `{label}`:\n{s}");
    }
    insta::assert_snapshot!(t.backend());
}

/// A controller run under `--allow-nonrobust` says so in the controller panel; one
/// that passes the family check adds nothing.
#[test]
fn a_study_controller_is_marked_not_robust() {
    let mut a = running();
    let ServerMessage::Hello(mut h) = shipped_hello() else {
        unreachable!()
    };
    h.controllers[0].family_failing = 58;
    a.on_message(ServerMessage::Hello(h));
    let s = text(&draw(&a, 120, 36));
    assert!(s.contains("NOT ROBUST: fails 58/98 plants"), "{s}");
    assert!(!text(&draw(&running(), 120, 36)).contains("NOT ROBUST"));
}

#[test]
fn fault() {
    let t = draw(&faulted(), 120, 36);
    let s = text(&t);
    for label in [
        "FAULT",
        "Faults (1)",
        "t=11.999s heartbeat of node 2",
        "CiA 402 fault",
    ] {
        assert!(s.contains(label), "missing `{label}`:\n{s}");
    }
    insta::assert_snapshot!(t.backend());
}

#[test]
fn disconnected() {
    let mut a = running();
    a.on_client(ClientEvent::Disconnected {
        reason: "the driver closed the connection".into(),
        attempt: 3,
    });
    let t = draw(&a, 120, 36);
    let s = text(&t);
    for label in [
        "DISCONNECTED",
        "the driver closed the connection",
        "retrying (attempt 3)",
        "NO DATA",
    ] {
        assert!(s.contains(label), "missing `{label}`:\n{s}");
    }
    insta::assert_snapshot!(t.backend());
}

#[test]
fn normal_at_80x24() {
    let t = draw(&running(), 80, 24);
    let s = text(&t);
    // Every chart, every status section and the keys are there at the smallest size.
    for label in [
        "tau_h",
        "e ",
        "omega_d",
        "phi_h",
        "Drive",
        "Controller 1/3",
        "Loop",
        "Table 2",
        "Recording",
        "Faults (0)",
        "E-STOP",
        "RUNNING",
    ] {
        assert!(s.contains(label), "missing `{label}`:\n{s}");
    }
    insta::assert_snapshot!(t.backend());
}

#[test]
fn fault_at_80x24() {
    insta::assert_snapshot!(draw(&faulted(), 80, 24).backend());
}

#[test]
fn selection_and_help_at_80x24() {
    let mut a = running();
    a.on_key(KeyEvent::new(KeyCode::Right, KeyModifiers::NONE));
    let t = draw(&a, 80, 24);
    assert!(text(&t).contains("▶ 2: tuned order:3"), "{}", text(&t));
    a.on_key(KeyEvent::new(KeyCode::Char('?'), KeyModifiers::NONE));
    let t = draw(&a, 80, 24);
    assert!(text(&t).contains("EMERGENCY STOP"));
    insta::assert_snapshot!(t.backend());
}

#[test]
fn small_terminals_do_not_panic() {
    for (w, h) in [(1, 1), (20, 5), (40, 10), (79, 23), (300, 100)] {
        let t = draw(&running(), w, h);
        assert_eq!(t.backend().buffer().area.width, w);
    }
}
