//! The driver's Unix-socket protocol: one JSON object per line, both ways.
//!
//! Client to driver: `{"cmd": "enable"}`, `"stop"`, `"estop"`, `"reset"`,
//! `{"cmd": "controller", "index": N}`, `{"cmd": "record", "on": true}`, `"view"` (this
//! connection becomes read-only), `"status"`; an optional `"id"` is echoed in the reply.
//! A client sends its first line within [`FIRST_LINE_S`] of connecting (a `status` or a
//! `view` will do), or the driver closes the connection.
//! Driver to client: `hello` on connect, `samples` batches (every cycle), `status` at
//! 10 Hz and in answer to `status`, `event`s, a `reply` to every command (`ok`, or
//! `error` with the reason), `lagged` when a connection fell behind and missed
//! messages, `recording_stopped` when a recording ended by itself (a write error), and
//! `bye` with the reason just before the driver closes a connection.
//!
//! These types are the protocol's one definition: the driver serializes them and its
//! clients (`sea-tui`) deserialize them. Every field the driver sends is required: a
//! field renamed or dropped on one side is a decode error on the other, not a default.

use std::collections::BTreeMap;

use serde::{Deserialize, Deserializer, Serialize};

use crate::metrics::{Percentiles, Table2};
use crate::telemetry::{Event, LoopState, Sample};

/// The wire format's version, sent in [`ServerMessage::Hello`]; bumped whenever a
/// message changes in a way an older peer cannot read. A client that finds another
/// version does not command the driver.
pub const PROTOCOL_VERSION: u32 = 2;

/// Seconds a new connection has to send its first line before the driver closes it
/// (so that connections left idle cannot take every slot of the connection limit).
pub const FIRST_LINE_S: u64 = 10;

/// Largest accepted command line, bytes.
pub const MAX_COMMAND_BYTES: usize = 4096;

/// A command from a client.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientCommand {
    /// Enable and render.
    Enable {
        /// Echoed in the reply.
        id: Option<u64>,
    },
    /// Ramp to zero and hold.
    Stop {
        /// Echoed in the reply.
        id: Option<u64>,
    },
    /// Quick stop now.
    Estop {
        /// Echoed in the reply.
        id: Option<u64>,
    },
    /// Clear a fault or emergency stop.
    Reset {
        /// Echoed in the reply.
        id: Option<u64>,
    },
    /// Switch controller (at rest).
    Controller {
        /// Echoed in the reply.
        id: Option<u64>,
        /// Index among the loaded controllers.
        index: u8,
    },
    /// Recording on or off.
    Record {
        /// Echoed in the reply.
        id: Option<u64>,
        /// On or off.
        on: bool,
    },
    /// Make this connection read-only.
    View {
        /// Echoed in the reply.
        id: Option<u64>,
    },
    /// Send a status message now.
    Status {
        /// Echoed in the reply.
        id: Option<u64>,
    },
}

impl ClientCommand {
    /// The echoed id.
    pub fn id(&self) -> Option<u64> {
        let mut copy = *self;
        *copy.id_slot()
    }

    /// The command carrying `new` as its id.
    pub fn with_id(mut self, new: u64) -> Self {
        *self.id_slot() = Some(new);
        self
    }

    fn id_slot(&mut self) -> &mut Option<u64> {
        match self {
            Self::Enable { id }
            | Self::Stop { id }
            | Self::Estop { id }
            | Self::Reset { id }
            | Self::Controller { id, .. }
            | Self::Record { id, .. }
            | Self::View { id }
            | Self::Status { id } => id,
        }
    }

    /// Whether the command changes the actuator or the run (refused to viewers).
    pub fn acts(&self) -> bool {
        !matches!(self, Self::View { .. } | Self::Status { .. })
    }
}

/// A loaded controller as clients see it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerInfo {
    /// Name.
    pub name: String,
    /// File.
    pub path: String,
    /// `Zd / Ks`.
    pub zd_ratio: f64,
    /// Design peaks from the file's `[design]` table, if any.
    #[serde(deserialize_with = "field::peaks")]
    pub design_peaks: Option<BTreeMap<String, f64>>,
    /// The requirement bounds it is held to: its `[design]` table's, else the paper's
    /// for its stiffness.
    #[serde(deserialize_with = "field::option")]
    pub design_bounds: Option<sea_synth::requirements::Requirements>,
    /// Passivity deficit at the loop rate, N s/m.
    #[serde(deserialize_with = "field::f64")]
    pub b_def_n_s_per_m: f64,
    /// Passive within the rig's margin at this loop rate.
    pub passive_at_rate: bool,
    /// Plants of the rig profile's family checked at this rate (`sea-synth analyze`'s
    /// dense grid).
    pub family_plants: u32,
    /// Of those, the plants on which the loop is unstable or needs more hand damping
    /// than the rig's margin: nonzero only for a controller run under
    /// `--allow-nonrobust` (a study).
    pub family_failing: u32,
}

/// Per-node bus status.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeStatus {
    /// Node id.
    pub id: u8,
    /// Role.
    pub role: String,
    /// Last NMT state from its heartbeat.
    #[serde(deserialize_with = "field::option")]
    pub nmt: Option<String>,
    /// Time since its last heartbeat, ms.
    #[serde(deserialize_with = "field::option")]
    pub heartbeat_age_ms: Option<f64>,
}

/// Loop timing over the run so far.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimingStatus {
    /// Wake-up lateness, us.
    pub late_us: PercentilesJson,
    /// Wake to RPDO sent, us.
    pub cycle_us: PercentilesJson,
    /// Cycles that woke more than half a period late.
    pub late_cycles: u64,
    /// Cycles with a missing TPDO.
    pub missing_cycles: u64,
}

/// [`Percentiles`] on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PercentilesJson {
    /// Median.
    #[serde(deserialize_with = "field::f64")]
    pub p50: f64,
    /// 99th percentile.
    #[serde(deserialize_with = "field::f64")]
    pub p99: f64,
    /// 99.9th percentile.
    #[serde(deserialize_with = "field::f64")]
    pub p999: f64,
    /// Largest.
    #[serde(deserialize_with = "field::f64")]
    pub max: f64,
}

impl From<Percentiles> for PercentilesJson {
    fn from(p: Percentiles) -> Self {
        Self {
            p50: p.p50,
            p99: p.p99,
            p999: p.p999,
            max: p.max,
        }
    }
}

/// The `hello` message: what a client must know of the driver before anything else.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    /// Protocol version ([`PROTOCOL_VERSION`]).
    pub version: u32,
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// `Ks`, Nm/rad.
    pub ks_nm_per_rad: f64,
    /// `omega_d` saturation, rad/s.
    pub omega_max_rad_s: f64,
    /// Loaded controllers.
    pub controllers: Vec<ControllerInfo>,
    /// Lockstep (simulation) timing.
    pub lockstep: bool,
}

/// A message from the driver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// Sent once on connect.
    Hello(Hello),
    /// Every cycle's sample since the last batch.
    Samples {
        /// The samples.
        samples: Vec<Sample>,
    },
    /// The driver's state at 10 Hz.
    Status(Box<Status>),
    /// Something happened.
    Event {
        /// The event.
        event: Event,
        /// Its text.
        text: String,
    },
    /// The answer to a command.
    Reply {
        /// The command's id.
        #[serde(deserialize_with = "field::option")]
        id: Option<u64>,
        /// Accepted.
        ok: bool,
        /// Why not.
        #[serde(deserialize_with = "field::option")]
        error: Option<String>,
        /// The loop's cycle count when the driver read the command (`null`: not a loop
        /// command, or not read whole).
        #[serde(deserialize_with = "field::option")]
        read_cycle: Option<u64>,
        /// The loop's cycle in which it took effect (`null`: it did not reach the loop).
        #[serde(deserialize_with = "field::option")]
        done_cycle: Option<u64>,
    },
    /// This connection fell behind: the driver dropped this many messages for it.
    Lagged {
        /// Messages dropped.
        messages: u64,
    },
    /// A recording ended by itself: a write to its file failed (a full disk, an I/O
    /// error, a file system turned read-only). The file holds whole records only; the
    /// control loop runs on.
    RecordingStopped {
        /// The file.
        path: String,
        /// Records in the file.
        records: u64,
        /// Records that could not be written.
        lost: u64,
        /// The OS error.
        cause: String,
    },
    /// The driver closes this connection now, for this reason.
    Bye {
        /// Why.
        reason: String,
    },
}

impl ServerMessage {
    /// The version a driver's line announces if it is a `hello`, read without the
    /// rest of it: a hello of another version may not decode as this one, and the
    /// client must still tell an incompatible driver from a broken one.
    pub fn hello_version(line: &str) -> Option<u32> {
        let v: serde_json::Value = serde_json::from_str(line).ok()?;
        if v.get("type")?.as_str()? != "hello" {
            return None;
        }
        v.get("version")?.as_u64()?.try_into().ok()
    }
}

/// The `status` message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// Loop state.
    pub state: LoopState,
    /// Drive CiA 402 state.
    #[serde(deserialize_with = "field::option")]
    pub drive_state: Option<String>,
    /// Controller index in use.
    pub controller: u8,
    /// The nodes.
    pub nodes: Vec<NodeStatus>,
    /// Timing.
    pub timing: TimingStatus,
    /// Bus load at the loop rate, percent of the bit rate (worst case with stuffing).
    #[serde(deserialize_with = "field::f64")]
    pub bus_load_percent: f64,
    /// Running Table 2 metrics (SNR at the end only).
    pub metrics: Table2,
    /// Recording file, if recording.
    #[serde(deserialize_with = "field::option")]
    pub recording: Option<String>,
    /// Records written.
    pub records: u64,
    /// Records of the current (or the last failed) recording that are not in its file.
    pub records_lost: u64,
    /// Why the last recording stopped by itself, while that cause holds (a new one is
    /// refused meanwhile); `null` when recordings may start.
    #[serde(deserialize_with = "field::option")]
    pub recording_error: Option<String>,
    /// Samples lost between the loop and the writer.
    pub samples_lost: u64,
    /// Long stalls of the loop: cycles that woke more than
    /// [`STALL_PERIODS`](crate::control_loop::STALL_PERIODS) periods late.
    pub long_stalls: u64,
    /// Faults so far, with loop time.
    pub faults: Vec<String>,
}

/// How the protocol's fields are read back where serde's derive alone would not do:
/// every one stays required (a field missing from a line is an error).
pub(crate) mod field {
    use super::*;

    /// An optional value, `null` when absent: serde's derive would also read a
    /// missing field as `None`, hiding a renamed one.
    pub fn option<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
        d: D,
    ) -> Result<Option<T>, D::Error> {
        Option::<T>::deserialize(d)
    }

    // serde_json writes a non-finite float (NaN where the driver could not compute a
    // value, an infinity) as `null`, which a plain float refuses: these read it as NaN.

    /// An `f64`, `null` read as NaN.
    pub fn f64<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }

    /// An `f32`, `null` read as NaN.
    pub fn f32<'de, D: Deserializer<'de>>(d: D) -> Result<f32, D::Error> {
        Ok(Option::<f32>::deserialize(d)?.unwrap_or(f32::NAN))
    }

    /// Design peaks by requirement (`null` when the file has none), a `null` peak
    /// read as NaN.
    pub fn peaks<'de, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Option<BTreeMap<String, f64>>, D::Error> {
        let m = Option::<BTreeMap<String, Option<f64>>>::deserialize(d)?;
        Ok(m.map(|m| {
            m.into_iter()
                .map(|(k, v)| (k, v.unwrap_or(f64::NAN)))
                .collect()
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_parse_and_bad_ones_say_why() {
        let c: ClientCommand =
            serde_json::from_str(r#"{"cmd":"controller","index":2,"id":7}"#).unwrap();
        assert_eq!(
            c,
            ClientCommand::Controller {
                id: Some(7),
                index: 2
            }
        );
        assert!(c.acts());
        let v: ClientCommand = serde_json::from_str(r#"{"cmd":"view"}"#).unwrap();
        assert!(!v.acts());
        let e = serde_json::from_str::<ClientCommand>(r#"{"cmd":"launch"}"#).unwrap_err();
        assert!(e.to_string().contains("unknown variant `launch`"), "{e}");
        let e = serde_json::from_str::<ClientCommand>(r#"{"cmd":"controller","index":300}"#)
            .unwrap_err();
        assert!(e.to_string().contains("300"), "{e}");
    }

    fn sample(cycle: u64, state: LoopState) -> Sample {
        Sample {
            cycle,
            t_s: cycle as f64 * 1e-3,
            phi_h: 0.25,
            phi_m: 0.2512,
            tau_h: 5.8e-5,
            tau_d: -0.00726,
            e: -0.0073,
            omega_d: -43.5,
            phi_m_rate: 1.25,
            statusword: 0x0237,
            state,
            controller: 2,
            flags: crate::telemetry::FLAG_LATE | crate::telemetry::FLAG_SATURATED,
            late_us: 12.5,
            cycle_us: 310.25,
            compute_us: 3.1,
        }
    }

    /// Every message kind, with representative values, as the driver sends them.
    fn every_message() -> Vec<ServerMessage> {
        use crate::telemetry::{FaultCause, LoopCommand};
        use sea_canopen::cia402;
        use sea_canopen::nmt::NmtState;
        let controller = ControllerInfo {
            name: "paper H-infinity, Zd = 0.6 Ks".into(),
            path: "controllers/paper-hinf-0.6.toml".into(),
            zd_ratio: 0.6,
            design_peaks: Some([("e".to_string(), 0.0080), ("u".to_string(), 0.81)].into()),
            design_bounds: Some(sea_synth::requirements::Requirements::paper(0.6)),
            b_def_n_s_per_m: 0.574,
            passive_at_rate: true,
            family_plants: 98,
            family_failing: 58,
        };
        let event = |event: Event| ServerMessage::Event {
            event,
            text: format!("t=0.100s {event:?}"),
        };
        vec![
            ServerMessage::Hello(Hello {
                version: PROTOCOL_VERSION,
                rate_hz: 1000.0,
                ks_nm_per_rad: 0.0484,
                omega_max_rad_s: 44.0,
                controllers: vec![
                    controller.clone(),
                    ControllerInfo {
                        design_peaks: None,
                        design_bounds: None,
                        passive_at_rate: false,
                        b_def_n_s_per_m: 2.5,
                        ..controller
                    },
                ],
                lockstep: true,
            }),
            ServerMessage::Samples {
                samples: vec![
                    sample(100, LoopState::Running),
                    sample(101, LoopState::Ramping),
                ],
            },
            ServerMessage::Status(Box::new(Status {
                state: LoopState::QuickStop,
                drive_state: Some("quick stop active".into()),
                controller: 1,
                nodes: vec![
                    NodeStatus {
                        id: 1,
                        role: "drive".into(),
                        nmt: Some("Operational".into()),
                        heartbeat_age_ms: Some(42.5),
                    },
                    NodeStatus {
                        id: 2,
                        role: "encoder".into(),
                        nmt: None,
                        heartbeat_age_ms: None,
                    },
                ],
                timing: TimingStatus {
                    late_us: PercentilesJson {
                        p50: 5.5,
                        p99: 40.0,
                        p999: 120.0,
                        max: 310.0,
                    },
                    cycle_us: PercentilesJson {
                        p50: 50.0,
                        p99: 180.0,
                        p999: 250.0,
                        max: 400.0,
                    },
                    late_cycles: 3,
                    missing_cycles: 1,
                },
                bus_load_percent: 47.5,
                metrics: Table2 {
                    samples: 9000,
                    max_abs_e_nm: 0.0077,
                    sse_nm2: 0.07743,
                    max_abs_omega_d_rad_s: 17.33,
                    snr_omega_d_db: 31.5,
                    du_rms_rad_s: 0.25,
                },
                recording: Some("/tmp/run.csv".into()),
                records: 9000,
                records_lost: 0,
                recording_error: None,
                samples_lost: 2,
                long_stalls: 1,
                faults: vec!["t=1.000s FAULT: heartbeat of node 2 timed out".into()],
            })),
            event(Event::State {
                cycle: 100,
                from: LoopState::Running,
                to: LoopState::QuickStop,
                cause: "emergency stop",
            }),
            event(Event::Drive {
                cycle: 101,
                state: Some(cia402::State::QuickStopActive),
                statusword: 0x0217,
            }),
            event(Event::Drive {
                cycle: 102,
                state: None,
                statusword: 0xffff,
            }),
            event(Event::Stall {
                cycle: 2100,
                late_ms: 2001,
            }),
            event(Event::Nmt {
                cycle: 0,
                node: 2,
                state: NmtState::PreOperational,
            }),
            event(Event::Emcy {
                cycle: 7,
                node: 1,
                code: 0x8130,
                register: 0x11,
                meaning: "heartbeat error",
            }),
            event(Event::Fault {
                cycle: 8,
                cause: FaultCause::Emcy {
                    node: 1,
                    code: 0x8130,
                },
            }),
            event(Event::Fault {
                cycle: 9,
                cause: FaultCause::TorqueLimit,
            }),
            event(Event::ControllerSwitched {
                cycle: 10,
                index: 3,
            }),
            event(Event::Command {
                cycle: 11,
                command: LoopCommand::SetController(2),
                refused: Some("controllers switch only at rest: stop first"),
            }),
            event(Event::Command {
                cycle: 12,
                command: LoopCommand::EmergencyStop,
                refused: None,
            }),
            event(Event::Warning {
                cycle: 13,
                what: "the drive did not enable",
            }),
            event(Event::Ended {
                cycle: 14,
                drive: Some(cia402::State::SwitchOnDisabled),
            }),
            ServerMessage::Reply {
                id: Some(4),
                ok: false,
                error: Some("not at rest".into()),
                read_cycle: Some(10),
                done_cycle: Some(11),
            },
            ServerMessage::Reply {
                id: None,
                ok: true,
                error: None,
                read_cycle: None,
                done_cycle: None,
            },
            ServerMessage::RecordingStopped {
                path: "run.csv".into(),
                records: 532,
                lost: 72,
                cause: "No space left on device (os error 28)".into(),
            },
            ServerMessage::Bye {
                reason: "too many connections".into(),
            },
            ServerMessage::Lagged { messages: 7 },
        ]
    }

    #[test]
    fn every_message_kind_round_trips() {
        for m in every_message() {
            let line = serde_json::to_string(&m).unwrap();
            assert!(!line.contains('\n'), "one line: {line}");
            let back: ServerMessage =
                serde_json::from_str(&line).unwrap_or_else(|e| panic!("{line}: {e}"));
            assert_eq!(back, m, "{line}");
        }
        for c in [
            ClientCommand::Enable { id: Some(1) },
            ClientCommand::Stop { id: None },
            ClientCommand::Estop { id: Some(3) },
            ClientCommand::Reset { id: Some(4) },
            ClientCommand::Controller {
                id: Some(5),
                index: 2,
            },
            ClientCommand::Record {
                id: Some(6),
                on: true,
            },
            ClientCommand::View { id: Some(0) },
            ClientCommand::Status { id: Some(8) },
        ] {
            let line = serde_json::to_string(&c).unwrap();
            assert_eq!(
                serde_json::from_str::<ClientCommand>(&line).unwrap(),
                c,
                "{line}"
            );
            assert_eq!(c.with_id(9).id(), Some(9));
        }
    }

    #[test]
    fn the_wire_format_is_unchanged() {
        // What clients of protocol 1 read: the derives must keep writing exactly this.
        let m = ServerMessage::Event {
            event: Event::Command {
                cycle: 3,
                command: crate::telemetry::LoopCommand::SetController(2),
                refused: Some("not at rest"),
            },
            text: "x".into(),
        };
        assert_eq!(
            serde_json::to_string(&m).unwrap(),
            r#"{"type":"event","event":{"event":"command","cycle":3,"command":{"set_controller":2},"refused":"not at rest"},"text":"x"}"#
        );
        assert_eq!(
            serde_json::to_string(&ClientCommand::Stop { id: Some(5) }).unwrap(),
            r#"{"cmd":"stop","id":5}"#
        );
        assert_eq!(
            serde_json::to_string(&ServerMessage::Lagged { messages: 7 }).unwrap(),
            r#"{"type":"lagged","messages":7}"#
        );
    }

    #[test]
    fn floats_the_driver_could_not_compute_come_back_as_nan() {
        let mut s = sample(1, LoopState::Fault);
        s.tau_h = f64::NAN;
        s.late_us = f32::INFINITY;
        let line = serde_json::to_string(&ServerMessage::Samples { samples: vec![s] }).unwrap();
        assert!(line.contains(r#""tau_h":null"#), "{line}");
        let ServerMessage::Samples { samples } = serde_json::from_str(&line).unwrap() else {
            panic!("not samples: {line}")
        };
        assert!(samples[0].tau_h.is_nan() && samples[0].late_us.is_nan());
        assert_eq!(samples[0].tau_d, s.tau_d);
    }

    #[test]
    fn a_missing_or_renamed_field_is_an_error_not_a_default() {
        let line = serde_json::to_string(&ServerMessage::Samples {
            samples: vec![sample(1, LoopState::Idle)],
        })
        .unwrap();
        let renamed = line.replace(r#""tau_h""#, r#""tau_spring""#);
        let e = serde_json::from_str::<ServerMessage>(&renamed).unwrap_err();
        assert!(e.to_string().contains("missing field `tau_h`"), "{e}");
        let e = serde_json::from_str::<ServerMessage>(r#"{"type":"reply","id":1,"ok":true}"#)
            .unwrap_err();
        assert!(e.to_string().contains("missing field `error`"), "{e}");
    }

    #[test]
    fn the_hello_version_is_read_without_the_rest() {
        let line = r#"{"type":"hello","version":2,"renamed_rate":1000.0}"#;
        assert!(serde_json::from_str::<ServerMessage>(line).is_err());
        assert_eq!(ServerMessage::hello_version(line), Some(2));
        assert_eq!(
            ServerMessage::hello_version(r#"{"type":"lagged","messages":7}"#),
            None
        );
        assert_eq!(ServerMessage::hello_version("not json"), None);
    }

    #[test]
    fn at_rest_is_where_the_loop_may_switch_controllers() {
        use LoopState::*;
        for s in [Idle, Holding, QuickStop, Fault] {
            assert!(s.at_rest(), "{s:?}");
        }
        for s in [Enabling, Running, Ramping, Disabling] {
            assert!(!s.at_rest(), "{s:?}");
        }
    }
}
