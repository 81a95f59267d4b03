//! The driver's socket protocol as the dashboard reads it: its own client-side types,
//! tolerant of fields it does not know (a newer driver) and of `null` for the floats the
//! driver could not compute (NaN on the wire), and the commands it sends.

use std::collections::BTreeMap;

use serde::{Deserialize, Deserializer};

/// A float that arrives as `null` when the driver had NaN.
fn nan_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// A message from the driver (one JSON line).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// Sent once on connect.
    Hello(Hello),
    /// Every cycle's sample since the last batch.
    Samples {
        /// The samples, in cycle order.
        samples: Vec<Sample>,
    },
    /// The driver's state (10 Hz).
    Status(Box<Status>),
    /// Something happened in the loop.
    Event {
        /// What, in machine form.
        event: EventBody,
        /// The driver's text for it (with its loop time).
        #[serde(default)]
        text: String,
    },
    /// The answer to a command.
    Reply(Reply),
    /// The connection fell behind and the driver dropped this many messages.
    Lagged {
        /// Messages dropped.
        #[serde(default)]
        messages: u64,
    },
    /// A message type this dashboard does not know (ignored).
    #[serde(other)]
    Unknown,
}

impl ServerMessage {
    /// Parses one line.
    pub fn parse(line: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(line)
    }
}

/// The driver's `hello`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct Hello {
    /// Protocol version.
    pub version: u32,
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// Spring stiffness `Ks`, Nm/rad.
    pub ks_nm_per_rad: f64,
    /// Saturation of `omega_d`, rad/s.
    pub omega_max_rad_s: f64,
    /// The loaded controllers, by index.
    pub controllers: Vec<ControllerInfo>,
    /// The driver runs in lockstep with a simulator.
    pub lockstep: bool,
}

/// A loaded controller.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct ControllerInfo {
    /// Name.
    pub name: String,
    /// File it was loaded from.
    pub path: String,
    /// Desired stiffness `Zd / Ks`.
    pub zd_ratio: f64,
    /// Peaks its design achieved, by requirement (`null` entries allowed).
    pub design_peaks: Option<BTreeMap<String, Option<f64>>>,
    /// The requirement bounds it is held to.
    pub design_bounds: Option<Bounds>,
    /// Passivity deficit of the sampled loop at the driver's rate, N s/m.
    #[serde(deserialize_with = "nan_if_null")]
    pub b_def_n_s_per_m: f64,
    /// Passive within the rig's margin at the driver's rate (checked at load).
    pub passive_at_rate: bool,
}

/// Requirement bounds (the paper's gamma_1..gamma_6 and the damping margin).
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct Bounds {
    /// Weighted error bound.
    pub gamma_1: Option<f64>,
    /// Control effort bound, rad/s per rad.
    pub gamma_2: Option<f64>,
    /// `d -> tau_h` bound.
    pub gamma_3: Option<f64>,
    /// `d -> u` bound (off when absent).
    pub gamma_4: Option<f64>,
    /// `n -> tau_h` bound above `w_n`.
    pub gamma_5: Option<f64>,
    /// `n -> u` bound (off when absent).
    pub gamma_6: Option<f64>,
    /// Damping the hand is relied on to add, N s/m.
    pub min_env_damping: Option<f64>,
}

/// The loop's state as the driver names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopState {
    /// Drive not enabled, waiting for an enable.
    #[default]
    Idle,
    /// Stepping the drive through the CiA 402 enable sequence.
    Enabling,
    /// Rendering the stiffness.
    Running,
    /// Ramping `omega_d` to zero after a stop.
    Ramping,
    /// Enabled, commanded to zero.
    Holding,
    /// Quick stop commanded.
    QuickStop,
    /// Disabling before exit.
    Disabling,
    /// A fault stopped the actuator.
    Fault,
    /// A state this dashboard does not know.
    #[serde(other)]
    Unknown,
}

impl LoopState {
    /// Upper-case label for the operator.
    pub fn label(self) -> &'static str {
        match self {
            Self::Idle => "IDLE",
            Self::Enabling => "ENABLING",
            Self::Running => "RUNNING",
            Self::Ramping => "RAMPING",
            Self::Holding => "HOLDING",
            Self::QuickStop => "QUICK STOP",
            Self::Disabling => "DISABLING",
            Self::Fault => "FAULT",
            Self::Unknown => "?",
        }
    }

    /// At rest: the driver accepts a controller switch (the states of its own rule in
    /// `sea_driver::control_loop`: the motor is not rendering).
    pub fn at_rest(self) -> bool {
        matches!(
            self,
            Self::Idle | Self::Holding | Self::QuickStop | Self::Fault
        )
    }
}

/// One control cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct Sample {
    /// Cycle number.
    pub cycle: u64,
    /// Loop time, s.
    #[serde(deserialize_with = "nan_if_null")]
    pub t_s: f64,
    /// Handle angle, rad.
    #[serde(deserialize_with = "nan_if_null")]
    pub phi_h: f64,
    /// Winch angle, rad.
    #[serde(deserialize_with = "nan_if_null")]
    pub phi_m: f64,
    /// Spring torque, Nm.
    #[serde(deserialize_with = "nan_if_null")]
    pub tau_h: f64,
    /// Desired torque, Nm.
    #[serde(deserialize_with = "nan_if_null")]
    pub tau_d: f64,
    /// Error, Nm.
    #[serde(deserialize_with = "nan_if_null")]
    pub e: f64,
    /// Commanded winch velocity, rad/s.
    #[serde(deserialize_with = "nan_if_null")]
    pub omega_d: f64,
    /// Winch rate, rad/s.
    #[serde(deserialize_with = "nan_if_null")]
    pub phi_m_rate: f64,
    /// The drive's statusword.
    pub statusword: u16,
    /// The loop's state.
    pub state: LoopState,
    /// Controller index in use.
    pub controller: u8,
    /// Flags (late, missing TPDOs, saturated).
    pub flags: u8,
    /// Wake-up lateness, us.
    #[serde(deserialize_with = "nan_if_null")]
    pub late_us: f64,
    /// Wake to RPDO sent, us.
    #[serde(deserialize_with = "nan_if_null")]
    pub cycle_us: f64,
}

/// A node on the bus.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct NodeStatus {
    /// Node id.
    pub id: u8,
    /// Role (`drive`, `encoder`).
    pub role: String,
    /// NMT state from its last heartbeat.
    pub nmt: Option<String>,
    /// Time since its last heartbeat, ms.
    pub heartbeat_age_ms: Option<f64>,
}

/// p50/p99/p99.9/max, us.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct Percentiles {
    /// Median.
    #[serde(deserialize_with = "nan_if_null")]
    pub p50: f64,
    /// 99th percentile.
    #[serde(deserialize_with = "nan_if_null")]
    pub p99: f64,
    /// 99.9th percentile.
    #[serde(deserialize_with = "nan_if_null")]
    pub p999: f64,
    /// Largest.
    #[serde(deserialize_with = "nan_if_null")]
    pub max: f64,
}

/// Loop timing so far.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct Timing {
    /// Wake-up lateness.
    pub late_us: Percentiles,
    /// Wake to RPDO sent.
    pub cycle_us: Percentiles,
    /// Cycles that woke more than half a period late.
    pub late_cycles: u64,
    /// Cycles with a missing TPDO.
    pub missing_cycles: u64,
}

/// The running Table 2 metrics.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct Metrics {
    /// Rendering cycles covered.
    pub samples: u64,
    /// `max |e|`, Nm.
    #[serde(deserialize_with = "nan_if_null")]
    pub max_abs_e_nm: f64,
    /// `sum e^2`, (Nm)^2.
    #[serde(deserialize_with = "nan_if_null")]
    pub sse_nm2: f64,
    /// `max |omega_d|`, rad/s.
    #[serde(deserialize_with = "nan_if_null")]
    pub max_abs_omega_d_rad_s: f64,
    /// SNR of `omega_d`, dB (NaN until the driver computes it).
    #[serde(deserialize_with = "nan_if_null")]
    pub snr_omega_d_db: f64,
}

/// The driver's `status`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct Status {
    /// Loop state.
    pub state: LoopState,
    /// Drive CiA 402 state, as text.
    pub drive_state: Option<String>,
    /// Controller index in use.
    pub controller: u8,
    /// The nodes.
    pub nodes: Vec<NodeStatus>,
    /// Loop timing.
    pub timing: Timing,
    /// Bus load, percent (worst case).
    #[serde(deserialize_with = "nan_if_null")]
    pub bus_load_percent: f64,
    /// Table 2 metrics so far.
    pub metrics: Metrics,
    /// Recording file, when recording.
    pub recording: Option<String>,
    /// Records written.
    pub records: u64,
    /// Samples lost between loop and service.
    pub samples_lost: u64,
    /// Faults with their loop times and causes.
    pub faults: Vec<String>,
}

/// The machine part of an event: its kind and cycle, plus what the dashboard uses.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct EventBody {
    /// `state`, `drive`, `nmt`, `emcy`, `fault`, `controller_switched`, `command`,
    /// `warning`, `ended`.
    pub event: String,
    /// Cycle it happened in.
    pub cycle: u64,
    /// For `state`: the new loop state.
    pub to: Option<LoopState>,
    /// For `controller_switched`: the index.
    pub index: Option<u8>,
}

/// The answer to a command.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct Reply {
    /// The command's id.
    pub id: Option<u64>,
    /// Accepted.
    pub ok: bool,
    /// Why not.
    pub error: Option<String>,
}

/// A command to the driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Enable and render.
    Enable,
    /// Ramp to zero and hold.
    Stop,
    /// Quick stop now.
    Estop,
    /// Clear a fault or an emergency stop.
    Reset,
    /// Switch to the loaded controller of this index (at rest).
    Controller(u8),
    /// Recording on or off.
    Record(bool),
    /// Make this connection read-only.
    View,
    /// Ask for a status message now.
    Status,
}

impl Command {
    /// The JSON line (without the newline) carrying `id`.
    pub fn to_line(self, id: u64) -> String {
        let v = match self {
            Self::Enable => serde_json::json!({"cmd": "enable", "id": id}),
            Self::Stop => serde_json::json!({"cmd": "stop", "id": id}),
            Self::Estop => serde_json::json!({"cmd": "estop", "id": id}),
            Self::Reset => serde_json::json!({"cmd": "reset", "id": id}),
            Self::Controller(i) => serde_json::json!({"cmd": "controller", "index": i, "id": id}),
            Self::Record(on) => serde_json::json!({"cmd": "record", "on": on, "id": id}),
            Self::View => serde_json::json!({"cmd": "view", "id": id}),
            Self::Status => serde_json::json!({"cmd": "status", "id": id}),
        };
        v.to_string()
    }

    /// Whether it acts on the actuator or the run (refused in `--view`).
    pub fn acts(self) -> bool {
        !matches!(self, Self::View | Self::Status)
    }

    /// Short name for messages.
    pub fn name(self) -> String {
        match self {
            Self::Enable => "enable".into(),
            Self::Stop => "stop".into(),
            Self::Estop => "emergency stop".into(),
            Self::Reset => "reset".into(),
            Self::Controller(i) => format!("switch to controller {}", i + 1),
            Self::Record(true) => "recording on".into(),
            Self::Record(false) => "recording off".into(),
            Self::View => "view".into(),
            Self::Status => "status".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_what_the_driver_sends_with_nulls_and_unknown_fields() {
        let m = ServerMessage::parse(
            r#"{"type":"samples","samples":[{"cycle":5,"t_s":0.005,"phi_h":0.1,"phi_m":0.2,"tau_h":null,"tau_d":-0.003,"e":0.001,"omega_d":1.5,"phi_m_rate":0.0,"statusword":1079,"state":"running","controller":1,"flags":16,"late_us":3.5,"cycle_us":40.0,"compute_us":2.0}]}"#,
        )
        .unwrap();
        let ServerMessage::Samples { samples } = m else {
            panic!("not samples: {m:?}")
        };
        assert_eq!(samples.len(), 1);
        let s = samples[0];
        assert_eq!(
            (s.cycle, s.state, s.controller, s.flags),
            (5, LoopState::Running, 1, 16)
        );
        assert!(s.tau_h.is_nan());
        assert_eq!(s.tau_d, -0.003);

        let m = ServerMessage::parse(r#"{"type":"status","state":"quick_stop","drive_state":"quick stop active","controller":0,"nodes":[{"id":1,"role":"drive","nmt":"Operational","heartbeat_age_ms":12.5}],"timing":{"late_us":{"p50":1,"p99":2,"p999":3,"max":4},"cycle_us":{"p50":1,"p99":null,"p999":3,"max":4},"late_cycles":2,"missing_cycles":1},"bus_load_percent":47.5,"metrics":{"samples":10,"max_abs_e_nm":0.1,"sse_nm2":0.2,"max_abs_omega_d_rad_s":3.0,"snr_omega_d_db":null},"recording":null,"records":0,"samples_lost":0,"faults":["t=1.000s FAULT: x"],"new_field":[1,2]}"#).unwrap();
        let ServerMessage::Status(st) = m else {
            panic!("not status")
        };
        assert_eq!(st.state, LoopState::QuickStop);
        assert_eq!(st.nodes[0].heartbeat_age_ms, Some(12.5));
        assert!(st.timing.cycle_us.p99.is_nan() && st.metrics.snr_omega_d_db.is_nan());
        assert_eq!(st.faults.len(), 1);

        let m = ServerMessage::parse(r#"{"type":"event","event":{"event":"state","cycle":100,"from":"running","to":"quick_stop","cause":"estop"},"text":"t=0.100s loop Running -> QuickStop (estop)"}"#).unwrap();
        let ServerMessage::Event { event, text } = m else {
            panic!("not an event")
        };
        assert_eq!(event.to, Some(LoopState::QuickStop));
        assert!(text.starts_with("t=0.100s"));
        let m = ServerMessage::parse(r#"{"type":"event","event":{"event":"command","cycle":3,"command":{"set_controller":2},"refused":"not at rest"},"text":"x"}"#).unwrap();
        assert!(matches!(m, ServerMessage::Event { ref event, .. } if event.event == "command"));

        assert_eq!(
            ServerMessage::parse(r#"{"type":"lagged","messages":7}"#).unwrap(),
            ServerMessage::Lagged { messages: 7 }
        );
        assert_eq!(
            ServerMessage::parse(r#"{"type":"future","x":1}"#).unwrap(),
            ServerMessage::Unknown
        );
        let m = ServerMessage::parse(r#"{"type":"reply","id":4,"ok":false,"error":"not at rest"}"#)
            .unwrap();
        assert_eq!(
            m,
            ServerMessage::Reply(Reply {
                id: Some(4),
                ok: false,
                error: Some("not at rest".into())
            })
        );
        assert!(ServerMessage::parse("not json").is_err());
    }

    #[test]
    fn parses_hello_with_bounds() {
        let m = ServerMessage::parse(r#"{"type":"hello","version":1,"rate_hz":1000.0,"ks_nm_per_rad":0.0484,"omega_max_rad_s":44.0,"controllers":[{"name":"k","path":"k.toml","zd_ratio":0.6,"design_peaks":{"e":0.001,"passivity":null},"design_bounds":{"gamma_1":0.016,"gamma_2":44.0,"gamma_3":0.03,"gamma_4":null,"gamma_5":0.3,"gamma_6":null,"w_e_hz":6.0,"weight_e":{"m":2.0,"a":0.1,"wb_hz":6.0}},"b_def_n_s_per_m":0.574,"passive_at_rate":true}],"lockstep":true}"#).unwrap();
        let ServerMessage::Hello(h) = m else {
            panic!("not hello")
        };
        let c = &h.controllers[0];
        assert_eq!(c.design_bounds.unwrap().gamma_1, Some(0.016));
        assert_eq!(c.design_peaks.as_ref().unwrap()["passivity"], None);
        assert!(c.passive_at_rate && h.lockstep);
    }

    #[test]
    fn commands_are_the_driver_s_json() {
        // The driver's own parser accepts every line the dashboard sends.
        for c in [
            Command::Enable,
            Command::Stop,
            Command::Estop,
            Command::Reset,
            Command::Controller(3),
            Command::Record(true),
            Command::View,
            Command::Status,
        ] {
            let line = c.to_line(9);
            let parsed: sea_driver::protocol::ClientCommand =
                serde_json::from_str(&line).unwrap_or_else(|e| panic!("{line}: {e}"));
            assert_eq!(parsed.id(), Some(9), "{line}");
            assert_eq!(parsed.acts(), c.acts(), "{line}");
        }
    }
}
