//! The driver's Unix-socket protocol: one JSON object per line, both ways.
//!
//! Client to driver: `{"cmd": "enable"}`, `"stop"`, `"estop"`, `"reset"`,
//! `{"cmd": "controller", "index": N}`, `{"cmd": "record", "on": true}`, `"view"` (this
//! connection becomes read-only), `"status"`; an optional `"id"` is echoed in the reply.
//! Driver to client: `hello` on connect, `samples` batches (every cycle), `status` at
//! 10 Hz, `event`s, and a `reply` to every command (`ok`, or `error` with the reason).

use serde::{Deserialize, Serialize};

use crate::metrics::{Percentiles, Table2};
use crate::telemetry::{Event, LoopState, Sample};

/// Largest accepted command line, bytes.
pub const MAX_COMMAND_BYTES: usize = 4096;

/// A command from a client.
#[derive(Debug, Clone, PartialEq, Deserialize)]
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
        match self {
            Self::Enable { id }
            | Self::Stop { id }
            | Self::Estop { id }
            | Self::Reset { id }
            | Self::Controller { id, .. }
            | Self::Record { id, .. }
            | Self::View { id }
            | Self::Status { id } => *id,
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
    pub design_peaks: Option<std::collections::BTreeMap<String, f64>>,
    /// The requirement bounds it is held to: its `[design]` table's, else the paper's
    /// for its stiffness.
    #[serde(default)]
    pub design_bounds: Option<sea_synth::requirements::Requirements>,
    /// Passivity deficit at the loop rate, N s/m.
    pub b_def_n_s_per_m: f64,
    /// Passive within the rig's margin at this loop rate.
    pub passive_at_rate: bool,
}

/// Per-node bus status.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeStatus {
    /// Node id.
    pub id: u8,
    /// Role.
    pub role: String,
    /// Last NMT state from its heartbeat.
    pub nmt: Option<String>,
    /// Time since its last heartbeat, ms.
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
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest.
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

/// A message from the driver.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// Sent once on connect.
    Hello {
        /// Protocol version (1).
        version: u32,
        /// Loop rate, Hz.
        rate_hz: f64,
        /// `Ks`, Nm/rad.
        ks_nm_per_rad: f64,
        /// `omega_d` saturation, rad/s.
        omega_max_rad_s: f64,
        /// Loaded controllers.
        controllers: Vec<ControllerInfo>,
        /// Lockstep (simulation) timing.
        lockstep: bool,
    },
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
        id: Option<u64>,
        /// Accepted.
        ok: bool,
        /// Why not.
        error: Option<String>,
    },
}

/// The `status` message.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Status {
    /// Loop state.
    pub state: LoopState,
    /// Drive CiA 402 state.
    pub drive_state: Option<String>,
    /// Controller index in use.
    pub controller: u8,
    /// The nodes.
    pub nodes: Vec<NodeStatus>,
    /// Timing.
    pub timing: TimingStatus,
    /// Bus load at the loop rate, percent of the bit rate (worst case with stuffing).
    pub bus_load_percent: f64,
    /// Running Table 2 metrics (SNR at the end only).
    pub metrics: Table2,
    /// Recording file, if recording.
    pub recording: Option<String>,
    /// Records written.
    pub records: u64,
    /// Samples lost between the loop and the writer.
    pub samples_lost: u64,
    /// Faults so far, with loop time.
    pub faults: Vec<String>,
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
}
