//! `sea-rig`: the rig file: node ids, COB-IDs, encoder scalings and limits of one physical rig.
//! Every key is optional; left out, it keeps the default of the paper's rig.
//!
//! ```toml
//! plant = "my-plant.toml"        # sea-synth plant file (Ks, r, gear, G1); default: paper
//! rate_hz = 1000.0               # control rate
//! min_env_damping = 1.0          # N s/m the hand may be relied on to add
//! [drive]
//! node_id = 1
//! increments_per_rev = 2000      # motor encoder increments per motor revolution
//! direction = -1                 # +1 or -1: winch angle phi_m per positive motor turn
//! heartbeat_ms = 100
//! rpdo_timeout_ms = 20           # the drive stops by itself without RPDO1 (0x2000:00)
//! heartbeat_consumer_ms = 150    # ... or without the master's heartbeat (0x1016:01)
//! [encoder]
//! node_id = 2
//! heartbeat_ms = 100
//! [bus]
//! sync_cob_id = 0x080
//! bitrate = 1000000
//! heartbeat_timeout_periods = 3
//! master_id = 0x7F               # the driver's heartbeat is 0x700 + master_id
//! master_heartbeat_ms = 50
//! missing_tpdo_ms = 3            # a TPDO missing from every SYNC this long is a fault
//! [limits]
//! max_abs_tau_h_nm = 0.15        # |tau_h| beyond: a cable may go slack
//! handle_travel_m = 0.025        # either side of zero
//! max_handle_speed_m_s = 1.0     # a faster encoder step is a glitch
//! ```
#![deny(missing_docs)]

use std::path::{Path, PathBuf};

use serde::Deserialize;

mod node;
pub use node::{NodeRole, PerNode};

use sea_synth::plant::SeaPlant;
use sea_synth::toml_file::{self, FileError};

/// The rig: the plant model and how its signals are carried on the bus.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// Physical parameters and `G1` (paper Table 1, eq. 15).
    pub plant: SeaPlant,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Damping the hand is relied on to add, N s/m: the largest sampled passivity
    /// deficit `b_def` a controller may have to be run.
    pub min_env_damping: f64,
    /// Drive node id (CiA 402).
    pub drive_id: u8,
    /// Encoder node id (CiA 406).
    pub encoder_id: u8,
    /// Motor encoder increments per motor revolution.
    pub increments_per_rev: f64,
    /// Sign of the winch angle `phi_m` per positive motor revolution. The paper's `G1`
    /// has a negative gain (a positive `omega_d` lowers `tau_h`), so a drive that turns
    /// positively for a positive target moves `phi_m` negatively: -1.
    pub direction: f64,
    /// Producer heartbeat time configured on the drive, ms.
    pub drive_heartbeat_ms: u16,
    /// Producer heartbeat time configured on the encoder, ms.
    pub encoder_heartbeat_ms: u16,
    /// A node is lost after this many heartbeat periods without one.
    pub heartbeat_timeout_periods: u32,
    /// COB-ID of SYNC.
    pub sync_cob_id: u16,
    /// Bus bit rate, bit/s (for bus-load figures).
    pub bitrate: u32,
    /// The driver's own node id as NMT master: its heartbeat is 0x700 + this.
    pub master_id: u8,
    /// Period of the master's heartbeat, ms.
    pub master_heartbeat_ms: u16,
    /// The drive's RPDO timeout (manufacturer object 0x2000:00 of the simulated drive,
    /// written at start-up), ms: without RPDO1 for this long the drive stops by itself.
    /// 0: not configured.
    pub drive_rpdo_timeout_ms: u16,
    /// The drive's consumer heartbeat time for the master (0x1016:01), ms. 0: not
    /// configured.
    pub drive_heartbeat_consumer_ms: u16,
    /// Safety limits of the mechanics.
    pub limits: Limits,
    /// The missing-TPDO patience, ms: a TPDO that answers none of the SYNCs sent over
    /// this long stops the actuator. 3 ms: three cycles at 1 kHz, as the driver always
    /// had; a node on a real bus answers within microseconds, so three missed answers
    /// in a row are a failure, not jitter, and the drive runs on the last command for
    /// that long (at 44 rad/s, 0.13 rad of winch, 6 mNm of spring). A host that stalls
    /// for tens of ms (a shared VM) needs more, and says so in its rig file.
    pub missing_tpdo_ms: u32,
}

/// What the mechanics allow; beyond, the supervisor stops the actuator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest spring torque `|tau_h|`, Nm: beyond, a cable could go slack.
    pub max_abs_tau_h_nm: f64,
    /// Handle travel either side of zero, m.
    pub handle_travel_m: f64,
    /// Fastest a hand can move the handle, m/s: a larger encoder step between two
    /// cycles is a glitch, not motion.
    pub max_handle_speed_m_s: f64,
}

impl Default for Limits {
    /// 0.15 Nm (3 rad of spring deflection, 22 mm of cable stretch), +-25 mm of travel,
    /// 1 m/s (a fast reach; the paper's 6 Hz chirp of 1 rad peaks at 0.27 m/s).
    fn default() -> Self {
        Self {
            max_abs_tau_h_nm: 0.15,
            handle_travel_m: 0.025,
            max_handle_speed_m_s: 1.0,
        }
    }
}

impl Default for Rig {
    fn default() -> Self {
        Self {
            plant: SeaPlant::default(),
            rate_hz: 1000.0,
            min_env_damping: 1.0,
            drive_id: 1,
            encoder_id: 2,
            increments_per_rev: 2000.0,
            direction: -1.0,
            drive_heartbeat_ms: 100,
            encoder_heartbeat_ms: 100,
            heartbeat_timeout_periods: 3,
            sync_cob_id: sea_canopen::cob::SYNC,
            bitrate: 1_000_000,
            master_id: 0x7F,
            master_heartbeat_ms: 50,
            drive_rpdo_timeout_ms: 20,
            drive_heartbeat_consumer_ms: 150,
            limits: Limits::default(),
            missing_tpdo_ms: 3,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    plant: Option<PathBuf>,
    rate_hz: Option<f64>,
    min_env_damping: Option<f64>,
    drive: Option<DriveTable>,
    encoder: Option<EncoderTable>,
    bus: Option<BusTable>,
    limits: Option<LimitsTable>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LimitsTable {
    max_abs_tau_h_nm: Option<f64>,
    handle_travel_m: Option<f64>,
    max_handle_speed_m_s: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DriveTable {
    node_id: Option<u8>,
    increments_per_rev: Option<f64>,
    direction: Option<i8>,
    heartbeat_ms: Option<u16>,
    rpdo_timeout_ms: Option<u16>,
    heartbeat_consumer_ms: Option<u16>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EncoderTable {
    node_id: Option<u8>,
    heartbeat_ms: Option<u16>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BusTable {
    sync_cob_id: Option<u16>,
    bitrate: Option<u32>,
    heartbeat_timeout_periods: Option<u32>,
    master_id: Option<u8>,
    master_heartbeat_ms: Option<u16>,
    missing_tpdo_ms: Option<u32>,
}

impl Rig {
    /// Reads a rig file; a relative `plant` path is relative to the rig file.
    pub fn from_file(path: &Path) -> Result<Self, FileError> {
        let (f, text): (RigFile, _) = toml_file::read(path)?;
        let err = |key: &str, msg: String| FileError::at_key(path, &text, key, msg);
        let mut rig = Self::default();
        if let Some(p) = f.plant {
            let p = path.parent().unwrap_or(Path::new(".")).join(p);
            rig.plant = SeaPlant::from_file(&p)?;
        }
        if let Some(r) = f.rate_hz {
            rig.rate_hz = check_rate(r).map_err(|m| err("rate_hz", m))?;
        }
        if let Some(b) = f.min_env_damping {
            if !(b.is_finite() && b >= 0.0) {
                return Err(err(
                    "min_env_damping",
                    format!("`min_env_damping` must be >= 0 N s/m, got {b}"),
                ));
            }
            rig.min_env_damping = b;
        }
        let node = |key: &str, id: u8| -> Result<u8, FileError> {
            if (1..=127).contains(&id) {
                Ok(id)
            } else {
                Err(err(
                    key,
                    format!("`{key}` must be a CANopen node id 1..=127, got {id}"),
                ))
            }
        };
        let heartbeat = |v: u16| -> Result<u16, FileError> {
            if v == 0 {
                Err(err("heartbeat_ms", "`heartbeat_ms` must be > 0: the driver supervises the nodes by their heartbeats".into()))
            } else {
                Ok(v)
            }
        };
        if let Some(d) = f.drive {
            if let Some(id) = d.node_id {
                rig.drive_id = node("node_id", id)?;
            }
            if let Some(n) = d.increments_per_rev {
                if !(n.is_finite() && n >= 1.0) {
                    return Err(err(
                        "increments_per_rev",
                        format!("`increments_per_rev` must be >= 1, got {n}"),
                    ));
                }
                rig.increments_per_rev = n;
            }
            if let Some(s) = d.direction {
                if s != 1 && s != -1 {
                    return Err(err(
                        "direction",
                        format!("`direction` must be 1 or -1, got {s}"),
                    ));
                }
                rig.direction = f64::from(s);
            }
            if let Some(h) = d.heartbeat_ms {
                rig.drive_heartbeat_ms = heartbeat(h)?;
            }
            if let Some(t) = d.rpdo_timeout_ms {
                rig.drive_rpdo_timeout_ms = t;
            }
            if let Some(t) = d.heartbeat_consumer_ms {
                rig.drive_heartbeat_consumer_ms = t;
            }
        }
        if let Some(e) = f.encoder {
            if let Some(id) = e.node_id {
                rig.encoder_id = node("node_id", id)?;
            }
            if let Some(h) = e.heartbeat_ms {
                rig.encoder_heartbeat_ms = heartbeat(h)?;
            }
        }
        if rig.drive_heartbeat_consumer_ms != 0
            && rig.drive_heartbeat_consumer_ms <= rig.master_heartbeat_ms
        {
            return Err(err(
                "heartbeat_consumer_ms",
                format!(
                    "`heartbeat_consumer_ms` ({} ms) must exceed the master's heartbeat period ({} ms)",
                    rig.drive_heartbeat_consumer_ms, rig.master_heartbeat_ms
                ),
            ));
        }
        if rig.master_id == rig.drive_id || rig.master_id == rig.encoder_id {
            return Err(err(
                "master_id",
                format!("`master_id` {} is also a node's id", rig.master_id),
            ));
        }
        if rig.drive_id == rig.encoder_id {
            return Err(err(
                "node_id",
                format!(
                    "the drive and the encoder both have node id {}",
                    rig.drive_id
                ),
            ));
        }
        if let Some(b) = f.bus {
            if let Some(id) = b.sync_cob_id {
                if id == 0 || id > 0x7FF {
                    return Err(err(
                        "sync_cob_id",
                        format!("`sync_cob_id` must be an 11-bit COB-ID 1..=0x7FF, got {id:#x}"),
                    ));
                }
                rig.sync_cob_id = id;
            }
            if let Some(r) = b.bitrate {
                if !(10_000..=1_000_000).contains(&r) {
                    return Err(err(
                        "bitrate",
                        format!(
                            "`bitrate` must be a classic CAN rate 10 kbit/s..1 Mbit/s, got {r}"
                        ),
                    ));
                }
                rig.bitrate = r;
            }
            if let Some(id) = b.master_id {
                rig.master_id = node("master_id", id)?;
            }
            if let Some(h) = b.master_heartbeat_ms {
                rig.master_heartbeat_ms = heartbeat(h)?;
            }
            if let Some(n) = b.heartbeat_timeout_periods {
                if n == 0 {
                    return Err(err(
                        "heartbeat_timeout_periods",
                        "`heartbeat_timeout_periods` must be >= 1".into(),
                    ));
                }
                rig.heartbeat_timeout_periods = n;
            }
            // The missing-TPDO patience (the real-time loop's inputs).
            if let Some(ms) = b.missing_tpdo_ms {
                if ms == 0 {
                    return Err(err(
                        "missing_tpdo_ms",
                        "`missing_tpdo_ms` must be >= 1 ms".into(),
                    ));
                }
                rig.missing_tpdo_ms = ms;
            }
        }
        if let Some(l) = f.limits {
            for (key, v, slot) in [
                (
                    "max_abs_tau_h_nm",
                    l.max_abs_tau_h_nm,
                    &mut rig.limits.max_abs_tau_h_nm,
                ),
                (
                    "handle_travel_m",
                    l.handle_travel_m,
                    &mut rig.limits.handle_travel_m,
                ),
                (
                    "max_handle_speed_m_s",
                    l.max_handle_speed_m_s,
                    &mut rig.limits.max_handle_speed_m_s,
                ),
            ] {
                if let Some(v) = v {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(err(
                            key,
                            format!("`{key}` must be a positive number, got {v}"),
                        ));
                    }
                    *slot = v;
                }
            }
        }
        Ok(rig)
    }

    /// Winch angle `phi_m` (rad) of a motor position in increments.
    pub fn phi_m_rad(&self, position_inc: i32) -> f64 {
        self.direction * f64::from(position_inc) * std::f64::consts::TAU
            / (self.increments_per_rev * self.plant.gear_ratio)
    }

    /// Motor position in increments of a winch angle (rounded: the encoder's resolution).
    pub fn position_inc(&self, phi_m_rad: f64) -> i32 {
        (self.direction * phi_m_rad * self.increments_per_rev * self.plant.gear_ratio
            / std::f64::consts::TAU)
            .round() as i32
    }

    /// Target velocity 0x60FF in motor rpm for a winch velocity command `omega_d`
    /// (rad/s): `omega_d` times the gear ratio, in rev/min, rounded. The drive tracks it
    /// positively; `phi_m` then moves by `direction` per motor turn, which with the
    /// paper's negative `G1` (`direction = -1`) is `d phi_m/dt ~ -omega_d`.
    pub fn target_rpm(&self, omega_d_rad_s: f64) -> i32 {
        (-self.direction * omega_d_rad_s * self.plant.gear_ratio * 60.0 / std::f64::consts::TAU)
            .round() as i32
    }

    /// The `omega_d` (rad/s at the winch) a target velocity in motor rpm stands for.
    pub fn omega_d_rad_s(&self, target_rpm: f64) -> f64 {
        -self.direction * target_rpm * std::f64::consts::TAU / (60.0 * self.plant.gear_ratio)
    }

    /// Motor velocity (rpm, rounded, as 0x606C reports it) of a winch rate `d phi_m/dt`.
    pub fn motor_rpm(&self, phi_m_rate_rad_s: f64) -> i32 {
        (self.direction * phi_m_rate_rad_s * self.plant.gear_ratio * 60.0 / std::f64::consts::TAU)
            .round() as i32
    }

    /// Winch rate `d phi_m/dt` (rad/s) of a motor velocity in rpm.
    pub fn phi_m_rate_rad_s(&self, motor_rpm: f64) -> f64 {
        self.direction * motor_rpm * std::f64::consts::TAU / (60.0 * self.plant.gear_ratio)
    }

    /// Handle angle `phi_h = x / r` (rad) of an encoder reading in micrometres.
    pub fn phi_h_rad(&self, position_um: i32) -> f64 {
        f64::from(position_um) * 1e-6 / self.plant.winch_radius_m
    }

    /// Encoder reading (micrometres, rounded) of a handle angle.
    pub fn position_um(&self, phi_h_rad: f64) -> i32 {
        (phi_h_rad * self.plant.winch_radius_m * 1e6).round() as i32
    }

    /// The slaves' node ids.
    pub fn node_ids(&self) -> PerNode<u8> {
        PerNode {
            drive: self.drive_id,
            encoder: self.encoder_id,
        }
    }

    /// Which slave has node id `id`, if either.
    pub fn role_of(&self, id: u8) -> Option<NodeRole> {
        NodeRole::ALL
            .into_iter()
            .find(|&r| self.node_ids()[r] == id)
    }

    /// The producer heartbeat times configured on the slaves, ms.
    pub fn heartbeat_ms(&self) -> PerNode<u16> {
        PerNode {
            drive: self.drive_heartbeat_ms,
            encoder: self.encoder_heartbeat_ms,
        }
    }

    /// Control period, s.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.rate_hz
    }
}

/// Checks a control rate: 10 Hz..10 kHz (beyond, a CAN bus cannot carry the PDOs).
pub fn check_rate(r: f64) -> Result<f64, String> {
    if r.is_finite() && (10.0..=10_000.0).contains(&r) {
        Ok(r)
    } else {
        Err(format!("the control rate must be 10..=10000 Hz, got {r}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("sea-rig-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn scalings_invert_and_follow_the_issue() {
        let rig = Rig::default();
        // 2000 inc per motor turn, 14:1: one winch turn is 28,000 increments.
        assert_eq!(rig.position_inc(-std::f64::consts::TAU), 28_000);
        assert!((rig.phi_m_rad(28_000) + std::f64::consts::TAU).abs() < 1e-12);
        // omega_d = 1 rad/s at the winch is 14 rad/s at the motor = 133.7 rpm; the
        // motor turning at it moves phi_m at -1 rad/s (the paper's negative G1).
        assert_eq!(rig.target_rpm(1.0), 134);
        assert!((rig.omega_d_rad_s(133.690) - 1.0).abs() < 1e-4);
        assert_eq!(rig.motor_rpm(-1.0), 134);
        assert!((rig.phi_m_rate_rad_s(133.690) + 1.0).abs() < 1e-4);
        // phi_h = x / 7.25 mm.
        assert_eq!(rig.position_um(1.0), 7250);
        assert!((rig.phi_h_rad(7250) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_rig_file_overrides_and_refuses_bad_keys() {
        let p = write(
            "ok.toml",
            "rate_hz = 2000.0\n[drive]\nnode_id = 5\ndirection = 1\n",
        );
        let rig = Rig::from_file(&p).unwrap();
        assert_eq!((rig.rate_hz, rig.drive_id, rig.direction), (2000.0, 5, 1.0));
        assert_eq!(rig.encoder_id, 2);

        let p = write("unknown.toml", "[drive]\nnode = 5\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("unknown field `node`"), "{e}");
        let p = write("id.toml", "[encoder]\nnode_id = 1\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("both have node id 1"), "{e}");
        let p = write("dir.toml", "[drive]\ndirection = 2\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("dir.toml:2") && e.contains("1 or -1"), "{e}");
        let p = write("rate.toml", "rate_hz = 0.0\n");
        assert!(
            Rig::from_file(&p)
                .unwrap_err()
                .to_string()
                .contains("10..=10000 Hz")
        );
    }

    #[test]
    fn the_missing_tpdo_patience_is_a_time_in_ms() {
        assert_eq!(Rig::default().missing_tpdo_ms, 3);
        let p = write("patience.toml", "[bus]\nmissing_tpdo_ms = 200\n");
        assert_eq!(Rig::from_file(&p).unwrap().missing_tpdo_ms, 200);
        let p = write("patience0.toml", "[bus]\nmissing_tpdo_ms = 0\n");
        let e = Rig::from_file(&p).unwrap_err().to_string();
        assert!(
            e.contains("patience0.toml:2") && e.contains(">= 1 ms"),
            "{e}"
        );
    }
}
