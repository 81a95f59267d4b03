//! Start-up of the bus as NMT master (CiA 301): reset communication, wait for each
//! node's boot-up, configure by SDO, check, then start. Runs before the control thread,
//! where blocking and allocating are fine.

use std::time::{Duration, Instant};

use sea_canopen::bus::{Bus, BusError, Incoming};
use sea_canopen::frame::Frame;
use sea_canopen::nmt::{NmtCommand, NmtState};
use sea_canopen::od;
use sea_canopen::sdo::{AbortCode, SdoClient, SdoError, Value};
use sea_rig::Rig;

/// Identity object 0x1018 of a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Identity {
    /// 0x1018:01.
    pub vendor_id: u32,
    /// 0x1018:02.
    pub product_code: u32,
    /// 0x1018:03.
    pub revision: u32,
    /// 0x1018:04.
    pub serial: u32,
}

/// A node the master has configured and started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Node {
    /// Node id.
    pub id: u8,
    /// What it is on this rig (`drive`, `encoder`).
    pub role: &'static str,
    /// Its identity.
    pub identity: Identity,
}

/// The bus after start-up: both nodes operational.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Operational {
    /// The CiA 402 drive.
    pub drive: Node,
    /// The CiA 406 handle encoder.
    pub encoder: Node,
}

/// Why start-up failed. The driver refuses to enable and says this.
#[derive(Debug, thiserror::Error)]
pub enum BringUpError {
    /// A node did not announce itself after the reset.
    #[error(
        "the {role} (node {node}) sent no boot-up message within {timeout:?} after NMT reset communication: is it powered, on this bus, and configured as node {node}?"
    )]
    NoBootUp {
        /// Node id.
        node: u8,
        /// Its role.
        role: &'static str,
        /// How long the master waited.
        timeout: Duration,
    },
    /// The drive did not take the cyclic synchronous velocity mode.
    #[error(
        "the drive (node {node}) reports mode of operation {got} in 0x6061 after 0x6060 = 9 was written: it does not support cyclic synchronous velocity (CSV)"
    )]
    WrongMode {
        /// Node id.
        node: u8,
        /// The mode it displays.
        got: i64,
    },
    /// An SDO transfer failed.
    #[error(transparent)]
    Sdo(#[from] SdoError),
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// The drive's RPDO timeout written in lockstep runs, ms: a simulation waits for its
/// cycles without deadlines, so the drive's own watchdog must not judge the host either.
pub const LOCKSTEP_RPDO_TIMEOUT_MS: u16 = 5000;

/// Start-up options.
#[derive(Debug, Clone, Copy)]
pub struct BringUpOptions {
    /// How long to wait for the boot-ups.
    pub boot_timeout: Duration,
    /// The SDO client.
    pub sdo: SdoClient,
    /// A lockstep (simulation) run: the drive's watchdogs get lockstep timeouts.
    pub lockstep: bool,
}

impl Default for BringUpOptions {
    fn default() -> Self {
        Self {
            boot_timeout: Duration::from_secs(3),
            sdo: SdoClient::default(),
            lockstep: false,
        }
    }
}

/// Brings the rig's bus up. `log` receives one line per step, and the frames seen
/// along the way that are not part of the exchange (EMCY, heartbeats) as
/// [`Incoming`]s via `other`.
pub fn bring_up(
    bus: &mut dyn Bus,
    rig: &Rig,
    opts: &BringUpOptions,
    log: &mut dyn FnMut(String),
    other: &mut dyn FnMut(Incoming),
) -> Result<Operational, BringUpError> {
    let nodes = [(rig.drive_id, "drive"), (rig.encoder_id, "encoder")];
    bus.send(&NmtCommand::ResetCommunication.frame(0))?;
    log(format!("NMT reset communication sent on {}", bus.name()));
    let mut booted = [false; 2];
    let deadline = Instant::now() + opts.boot_timeout;
    while !booted.iter().all(|b| *b) {
        let left = deadline.saturating_duration_since(Instant::now());
        match bus.recv(left)? {
            Some(Incoming::Frame(f)) => match NmtState::decode(&f) {
                Some((id, NmtState::BootUp)) => {
                    if let Some(i) = nodes.iter().position(|(n, _)| *n == id) {
                        booted[i] = true;
                        log(format!("boot-up from the {} (node {id})", nodes[i].1));
                    }
                }
                _ => other(Incoming::Frame(f)),
            },
            Some(e) => other(e),
            None => {
                let i = booted.iter().position(|b| !b).expect("one is missing");
                return Err(BringUpError::NoBootUp {
                    node: nodes[i].0,
                    role: nodes[i].1,
                    timeout: opts.boot_timeout,
                });
            }
        }
    }
    let sdo = &opts.sdo;
    let mut identity = |bus: &mut dyn Bus, id: u8| -> Result<Identity, SdoError> {
        let mut read = |a| sdo.read(bus, id, a, other).map(|v| v.as_u32());
        Ok(Identity {
            vendor_id: read(od::VENDOR_ID)?,
            product_code: read(od::PRODUCT_CODE)?,
            revision: read(od::REVISION)?,
            serial: read(od::SERIAL)?,
        })
    };
    let drive_identity = identity(bus, rig.drive_id)?;
    let encoder_identity = identity(bus, rig.encoder_id)?;
    for (id, role, ident) in [
        (rig.drive_id, "drive", drive_identity),
        (rig.encoder_id, "encoder", encoder_identity),
    ] {
        log(format!(
            "{role} (node {id}): vendor {:#010x}, product {:#010x}, revision {:#010x}, serial {}",
            ident.vendor_id, ident.product_code, ident.revision, ident.serial
        ));
    }
    for (id, ms) in [
        (rig.drive_id, rig.drive_heartbeat_ms),
        (rig.encoder_id, rig.encoder_heartbeat_ms),
    ] {
        sdo.write(bus, id, od::PRODUCER_HEARTBEAT_MS, Value::u16(ms), other)?;
    }
    log(format!(
        "producer heartbeat 0x1017 = {} ms (drive), {} ms (encoder)",
        rig.drive_heartbeat_ms, rig.encoder_heartbeat_ms
    ));
    sdo.write(
        bus,
        rig.drive_id,
        od::MODES_OF_OPERATION,
        Value::i8(od::MODE_CSV),
        other,
    )?;
    let mode = sdo
        .read(bus, rig.drive_id, od::MODES_OF_OPERATION_DISPLAY, other)?
        .as_i64();
    if mode != i64::from(od::MODE_CSV) {
        return Err(BringUpError::WrongMode {
            node: rig.drive_id,
            got: mode,
        });
    }
    log("drive mode 0x6060 = 9 (cyclic synchronous velocity), confirmed by 0x6061".into());
    // The quick stop ramp (CiA 402 0x6085): the loop's quick-stop timeout assumes it.
    let decel = rig.quick_stop.deceleration_rpm_s;
    match sdo.write(
        bus,
        rig.drive_id,
        od::QUICK_STOP_DECELERATION,
        Value::u32(decel),
        other,
    ) {
        Ok(()) => log(format!(
            "drive quick stop deceleration 0x6085 = {decel} rpm/s"
        )),
        Err(SdoError::Abort { code, .. })
            if code == AbortCode::NO_OBJECT || code == AbortCode::NO_SUBINDEX =>
        {
            log(format!(
                "drive has no 0x6085: its own quick stop ramp applies; the loop's quick-stop timeout assumes {decel} rpm/s"
            ))
        }
        Err(e) => return Err(e.into()),
    }
    // The drive's own watchdogs: it stops by itself if this driver dies.
    let slow = |ms: u16| {
        if opts.lockstep {
            ms.max(LOCKSTEP_RPDO_TIMEOUT_MS)
        } else {
            ms
        }
    };
    if rig.drive_rpdo_timeout_ms > 0 {
        let ms = slow(rig.drive_rpdo_timeout_ms);
        sdo.write(
            bus,
            rig.drive_id,
            od::RPDO_TIMEOUT_MS,
            Value::u16(ms),
            other,
        )?;
        log(format!("drive RPDO timeout 0x2000 = {ms} ms"));
    }
    if rig.drive_heartbeat_consumer_ms > 0 {
        let ms = slow(rig.drive_heartbeat_consumer_ms);
        let v = u32::from(rig.master_id) << 16 | u32::from(ms);
        sdo.write(
            bus,
            rig.drive_id,
            od::CONSUMER_HEARTBEAT_1,
            Value::u32(v),
            other,
        )?;
        log(format!(
            "drive consumer heartbeat 0x1016:01 = master node {} within {ms} ms",
            rig.master_id
        ));
    }
    for (id, _) in nodes {
        bus.send(&NmtCommand::Start.frame(id))?;
    }
    log("NMT start: both nodes operational".into());
    Ok(Operational {
        drive: Node {
            id: rig.drive_id,
            role: "drive",
            identity: drive_identity,
        },
        encoder: Node {
            id: rig.encoder_id,
            role: "encoder",
            identity: encoder_identity,
        },
    })
}

/// The SYNC frame of the rig (no counter).
pub fn sync_frame(rig: &Rig) -> Frame {
    Frame::new(rig.sync_cob_id, &[]).expect("checked COB-ID")
}
