//! Messages as the driver sends them, for the dashboard's tests.

use sea_driver::metrics::Table2;
use sea_driver::protocol::{
    ControllerInfo, Hello, NodeStatus, PROTOCOL_VERSION, PercentilesJson, ServerMessage, Status,
    TimingStatus,
};
use sea_driver::telemetry::{LoopState, Sample};
use sea_synth::requirements::Requirements;

/// A loaded controller held to the paper's bounds with its own `gamma_1`.
pub fn controller(name: &str, zd: f64, b_def: f64, gamma_1: f64) -> ControllerInfo {
    ControllerInfo {
        name: name.into(),
        path: format!("controllers/{name}.toml"),
        zd_ratio: zd,
        design_peaks: None,
        design_bounds: Some(Requirements {
            gamma_1,
            ..Requirements::paper(zd)
        }),
        b_def_n_s_per_m: b_def,
        passive_at_rate: b_def <= 1.0,
        family_plants: 98,
        family_failing: 0,
    }
}

/// The hello of a 1 kHz lockstep driver with these controllers.
pub fn hello(controllers: Vec<ControllerInfo>) -> ServerMessage {
    ServerMessage::Hello(Hello {
        version: PROTOCOL_VERSION,
        rate_hz: 1000.0,
        ks_nm_per_rad: 0.0484,
        omega_max_rad_s: 44.0,
        controllers,
        lockstep: true,
    })
}

/// A status with both nodes operational, recording, and these faults.
pub fn status(state: LoopState, drive: &str, faults: Vec<String>) -> Status {
    let p = |p50, p99| PercentilesJson {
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
        timing: TimingStatus {
            late_us: p(55.0, 310.0),
            cycle_us: p(40.0, 180.0),
            late_cycles: 3,
            missing_cycles: 0,
        },
        bus_load_percent: 47.5,
        metrics: Table2 {
            samples: 9000,
            max_abs_e_nm: 0.0077,
            sse_nm2: 0.07743,
            max_abs_omega_d_rad_s: 17.33,
            snr_omega_d_db: f64::NAN,
            du_rms_rad_s: f64::NAN,
        },
        recording: Some("/tmp/run.csv".into()),
        records: 9000,
        records_lost: 0,
        recording_error: None,
        samples_lost: 0,
        long_stalls: 0,
        faults,
    }
}

/// A cycle at loop time `t` with every signal zero.
pub fn sample(t: f64, state: LoopState, statusword: u16) -> Sample {
    Sample {
        cycle: (t * 1000.0).round() as u64,
        t_s: t,
        phi_h: 0.0,
        phi_m: 0.0,
        tau_h: 0.0,
        tau_d: 0.0,
        e: 0.0,
        omega_d: 0.0,
        phi_m_rate: 0.0,
        statusword,
        state,
        controller: 0,
        flags: 0,
        late_us: 10.0,
        cycle_us: 40.0,
        compute_us: 2.0,
    }
}
