//! Snapshot tests of the whole screen on ratatui's TestBackend: normal, fault,
//! disconnected, help, and the smallest supported terminal (80x24).

use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

use super::render;
use crate::app::App;
use crate::client::ClientEvent;
use crate::wire::{
    Bounds, ControllerInfo, EventBody, Hello, LoopState, Metrics, NodeStatus, Percentiles, Sample,
    ServerMessage, Status, Timing,
};

fn controller(name: &str, zd: f64, b_def: f64, gamma_1: f64) -> ControllerInfo {
    ControllerInfo {
        name: name.into(),
        path: format!("controllers/{name}.toml"),
        zd_ratio: zd,
        design_peaks: None,
        design_bounds: Some(Bounds {
            gamma_1: Some(gamma_1),
            gamma_2: Some(44.0),
            gamma_3: Some(0.03),
            gamma_4: None,
            gamma_5: Some(0.3),
            gamma_6: None,
            min_env_damping: Some(1.0),
        }),
        b_def_n_s_per_m: b_def,
        passive_at_rate: b_def <= 1.0,
    }
}

fn hello() -> Hello {
    Hello {
        version: 1,
        rate_hz: 1000.0,
        ks_nm_per_rad: 0.0484,
        omega_max_rad_s: 44.0,
        controllers: vec![
            controller(
                "paper H-infinity, 3rd order, Zd = 0.6 Ks",
                0.6,
                0.574,
                0.016,
            ),
            controller("tuned order:3, Zd = 0 Ks", 0.0, 0.2, 0.054),
            controller("tuned order:3, Zd = 0.3 Ks", 0.3, 0.15, 0.029),
        ],
        lockstep: true,
    }
}

fn status(state: LoopState, drive: &str, faults: Vec<String>) -> Status {
    let p = |p50, p99| Percentiles {
        p50,
        p99,
        p999: p99 * 2.0,
        max: p99 * 3.0,
    };
    Status {
        state,
        drive_state: Some(drive.into()),
        controller: 0,
        nodes: vec![
            NodeStatus {
                id: 1,
                role: "drive".into(),
                nmt: Some("Operational".into()),
                heartbeat_age_ms: Some(42.0),
            },
            NodeStatus {
                id: 2,
                role: "encoder".into(),
                nmt: Some("Operational".into()),
                heartbeat_age_ms: Some(17.0),
            },
        ],
        timing: Timing {
            late_us: p(55.0, 310.0),
            cycle_us: p(40.0, 180.0),
            late_cycles: 3,
            missing_cycles: 0,
        },
        bus_load_percent: 47.5,
        metrics: Metrics {
            samples: 9000,
            max_abs_e_nm: 0.0077,
            sse_nm2: 0.07743,
            max_abs_omega_d_rad_s: 17.33,
            snr_omega_d_db: f64::NAN,
        },
        recording: Some("/tmp/run.csv".into()),
        records: 9000,
        samples_lost: 0,
        faults,
    }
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
            }
        })
        .collect()
}

fn running() -> App {
    let mut a = App::new("demo", false);
    a.on_client(ClientEvent::Connected);
    a.on_message(ServerMessage::Hello(hello()));
    a.on_message(ServerMessage::Status(Box::new(status(
        LoopState::Running,
        "operation enabled",
        Vec::new(),
    ))));
    a.on_message(ServerMessage::Event {
        event: EventBody {
            event: "state".into(),
            cycle: 2000,
            to: Some(LoopState::Running),
            index: None,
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
        event: EventBody {
            event: "fault".into(),
            cycle: 11_999,
            ..EventBody::default()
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
