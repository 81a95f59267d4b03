//! Start-up of the bus as NMT master (CiA 301): reset communication, wait for each
//! node's boot-up, configure by SDO, check, then start. Runs before the control thread,
//! where blocking and allocating are fine.
//!
//! Only standard objects are written unless the rig file names more:
//!
//! 1. device type 0x1000 and identity 0x1018 read on both nodes and checked against the
//!    rig file's `[drive.identity]` and `[encoder.identity]` before anything is written
//!    (a node that reports another value is refused: [`BringUpError::IdentityMismatch`]);
//!    device name 0x1008 and software version 0x100A (VISIBLE_STRING, read by segmented
//!    SDO when longer than 4 bytes) read and logged where the node has them; then the
//!    producer heartbeat 0x1017 on both nodes;
//! 2. the PDOs the CiA 301 way (7.4.8.10/.11: disable by 0x1x00:01 bit 31, mapping count 0,
//!    entries, count, transmission type 1 = synchronous, enable), then every entry read
//!    back: drive TPDO1 0x1800/0x1A00, TPDO2 0x1801/0x1A01, RPDO1 0x1400/0x1600, encoder
//!    TPDO1 0x1800/0x1A00, with the rig file's layout. A drive whose mapping is fixed
//!    (it aborts the writes) is accepted when the read-back shows the wanted layout;
//! 3. mode 0x6060 = 9 (cyclic synchronous velocity), checked in 0x6061 (CiA 402);
//! 4. the reaction to a lost master (optional objects; a drive without one is logged and
//!    start-up goes on, unless the rig file lists it in `required`): consumer heartbeat
//!    0x1016:01 (CiA 301), abort connection option code 0x6007 = 3 (quick stop; CiA
//!    402-2: 0 no action, 1 fault signal, 2 disable voltage, 3 quick stop), quick stop
//!    option code 0x605A = 2 (CiA 402-2: slow down on the quick stop ramp, then Switch on
//!    disabled), and the RPDO deadline in RPDO1's event timer 0x1400:05 (CiA 301: for an
//!    RPDO, the time within which the next must come);
//! 5. the rig file's `[[drive.sdo]]` vendor objects, in order, each read back;
//! 6. NMT start.

use std::time::{Duration, Instant};

use sea_canopen::bus::{Bus, BusError, Incoming};
use sea_canopen::cob;
use sea_canopen::frame::Frame;
use sea_canopen::nmt::{NmtCommand, NmtState};
use sea_canopen::od::{self, Address};
use sea_canopen::pdo::Mapped;
use sea_canopen::sdo::{AbortCode, SdoClient, SdoError, Value};
use sea_rig::{FoundIdentity, IdentityDifference, LossObject, Rig};

/// Device type 0x1000 and identity object 0x1018 of a node (CiA 301).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Identity {
    /// 0x1000: bits 0-15 the device profile (402, 406), bits 16-31 additional
    /// information.
    pub device_type: u32,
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
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Node {
    /// Node id.
    pub id: u8,
    /// What it is on this rig (`drive`, `encoder`).
    pub role: &'static str,
    /// Its identity.
    pub identity: Identity,
    /// Its manufacturer device name 0x1008 (CiA 301 VISIBLE_STRING), `None` when it has
    /// none (the object is optional).
    pub device_name: Option<String>,
    /// Its manufacturer software version 0x100A, `None` when it has none.
    pub software_version: Option<String>,
}

/// The bus after start-up: both nodes operational.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Operational {
    /// The CiA 402 drive.
    pub drive: Node,
    /// The CiA 406 handle encoder.
    pub encoder: Node,
}

/// Why start-up failed. The driver refuses to enable and says this.
#[derive(Debug, thiserror::Error)]
pub enum BringUpError {
    /// Another master is on the bus: its SYNC or its heartbeat was heard before the
    /// NMT reset, which was therefore not sent.
    #[error(
        "another CANopen master is on this bus (COB-ID {cob_id:#05x}: its SYNC or heartbeat was heard before start-up): stop it first, or give this driver another bus; nothing was sent"
    )]
    OtherMaster {
        /// The COB-ID heard.
        cob_id: u16,
    },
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
    /// A PDO could not be configured: the node refused the CiA 301 sequence and the
    /// read-back does not show the wanted layout (or a write was taken but reads back
    /// otherwise).
    #[error("{0}")]
    PdoRefused(Box<PdoRefusal>),
    /// An object the rig file lists in `required` is missing on the drive.
    #[error(
        "the drive (node {node}) has no {object:#06x}:{sub:02x} ({what}): SDO abort {code}; the rig file requires it (`[drive] required` lists `{key}`)",
        object = addr.index, sub = addr.sub
    )]
    RequiredMissing {
        /// Node id.
        node: u8,
        /// The object.
        addr: Address,
        /// What it is for.
        what: &'static str,
        /// Its name in `required`.
        key: &'static str,
        /// The abort.
        code: AbortCode,
    },
    /// A value written reads back otherwise.
    #[error(
        "the {role} (node {node}) reads back {object:#06x}:{sub:02x} as {read:#x} after {wrote:#x} was written ({what})",
        object = addr.index, sub = addr.sub
    )]
    ReadBack {
        /// Node id.
        node: u8,
        /// Its role.
        role: &'static str,
        /// The object.
        addr: Address,
        /// What was written.
        wrote: u32,
        /// What was read.
        read: u32,
        /// Where the value came from.
        what: String,
    },
    /// A node reports another device type or identity than the rig file expects;
    /// nothing was written to either node.
    #[error(
        "the {role} (node {node}) is not the device the rig file expects: {}; nothing was configured. Is `[{role}] node_id` right (another device may have this id)? If this is the right device, correct `[{role}.identity]` in the rig file",
        differences.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")
    )]
    IdentityMismatch {
        /// Node id.
        node: u8,
        /// Its role.
        role: &'static str,
        /// Each value that differs, expected and found.
        differences: Vec<IdentityDifference>,
    },
    /// An SDO transfer failed.
    #[error(transparent)]
    Sdo(#[from] SdoError),
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// The details of [`BringUpError::PdoRefused`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "the {role} (node {node}) {pdo} ({comm:#06x} / {map:#06x}) is not as the rig file asks: {why}; it holds COB-ID {found_cob_id}, transmission type {found_transmission}, mapping [{found}] where COB-ID {wanted_cob_id:#x}, transmission type 1, mapping [{wanted}] are needed (a drive with a fixed mapping needs the rig file's `[{role}.pdo]` layout to be the one it has)"
)]
pub struct PdoRefusal {
    /// Node id.
    pub node: u8,
    /// Its role.
    pub role: &'static str,
    /// `TPDO1`, `TPDO2`, `RPDO1`.
    pub pdo: &'static str,
    /// The communication parameter record.
    pub comm: u16,
    /// The mapping parameter record.
    pub map: u16,
    /// The abort that refused a write, or the read-back that differed.
    pub why: String,
    /// The COB-ID entry read back (hex), or why it could not be read.
    pub found_cob_id: String,
    /// The transmission type read back, or why it could not be read.
    pub found_transmission: String,
    /// The mapping read back.
    pub found: String,
    /// The COB-ID wanted.
    pub wanted_cob_id: u16,
    /// The mapping wanted.
    pub wanted: String,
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
    /// How long to listen for another master (its SYNC or its heartbeat) before the
    /// NMT reset, which would reset the nodes under it.
    pub other_master_window: Duration,
}

impl Default for BringUpOptions {
    /// 3 s for the boot-ups; 100 ms of listening, a hundred SYNCs of a master running
    /// at 1 kHz and at least one heartbeat of one whose heartbeat period is 100 ms or
    /// less.
    fn default() -> Self {
        Self {
            boot_timeout: Duration::from_secs(3),
            sdo: SdoClient::default(),
            lockstep: false,
            other_master_window: Duration::from_millis(100),
        }
    }
}

/// Listens for `window` for frames only a master sends (the rig's SYNC COB-ID, the
/// master's heartbeat 0x700 + `master_id`): a second driver must not reset the nodes
/// under one that runs.
pub fn check_no_other_master(
    bus: &mut dyn Bus,
    rig: &Rig,
    window: Duration,
    other: &mut dyn FnMut(Incoming),
) -> Result<(), BringUpError> {
    let deadline = Instant::now() + window;
    let heartbeat = cob::heartbeat(rig.master_id);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(());
        }
        match bus.recv(left)? {
            Some(Incoming::Frame(f)) if f.id() == rig.sync_cob_id || f.id() == heartbeat => {
                return Err(BringUpError::OtherMaster { cob_id: f.id() });
            }
            Some(i) => other(i),
            None => return Ok(()),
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
    check_no_other_master(bus, rig, opts.other_master_window, other)?;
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
            device_type: read(od::DEVICE_TYPE)?,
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
            "{role} (node {id}): device type {:#010x}, vendor {:#010x}, product {:#010x}, revision {:#010x}, serial {}",
            ident.device_type, ident.vendor_id, ident.product_code, ident.revision, ident.serial
        ));
    }
    check_identity(rig, "drive", rig.drive_id, &drive_identity, log)?;
    check_identity(rig, "encoder", rig.encoder_id, &encoder_identity, log)?;
    let mut strings = [(None, None), (None, None)];
    for (i, (id, role)) in nodes.iter().enumerate() {
        strings[i] = (
            optional_string(bus, sdo, *id, role, DEVICE_NAME, "device name", log, other)?,
            optional_string(
                bus,
                sdo,
                *id,
                role,
                SOFTWARE_VERSION,
                "software version",
                log,
                other,
            )?,
        );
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
    for pdo in pdos(rig) {
        configure_pdo(bus, sdo, &pdo, log, other)?;
    }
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
    communication_loss(bus, rig, opts, log, other)?;
    vendor_sdos(bus, rig, opts, log, other)?;
    for (id, _) in nodes {
        bus.send(&NmtCommand::Start.frame(id))?;
    }
    log("NMT start: both nodes operational".into());
    let [(drive_name, drive_version), (encoder_name, encoder_version)] = strings;
    Ok(Operational {
        drive: Node {
            id: rig.drive_id,
            role: "drive",
            identity: drive_identity,
            device_name: drive_name,
            software_version: drive_version,
        },
        encoder: Node {
            id: rig.encoder_id,
            role: "encoder",
            identity: encoder_identity,
            device_name: encoder_name,
            software_version: encoder_version,
        },
    })
}

/// 0x1008 manufacturer device name (CiA 301, VISIBLE_STRING, optional).
pub const DEVICE_NAME: Address = Address {
    index: 0x1008,
    sub: 0,
};
/// 0x100A manufacturer software version (CiA 301, VISIBLE_STRING, optional).
pub const SOFTWARE_VERSION: Address = Address {
    index: 0x100A,
    sub: 0,
};

/// Compares what node `id` reported with the rig file's `[role.identity]`.
fn check_identity(
    rig: &Rig,
    role: &'static str,
    id: u8,
    found: &Identity,
    log: &mut dyn FnMut(String),
) -> Result<(), BringUpError> {
    let expected = match role {
        "drive" => &rig.identity.drive,
        _ => &rig.identity.encoder,
    };
    if expected.is_empty() {
        log(format!(
            "{role} (node {id}): the rig file states no `[{role}.identity]`: any device at node {id} is taken"
        ));
        return Ok(());
    }
    let differences = expected.differences(&FoundIdentity {
        device_type: found.device_type,
        vendor: found.vendor_id,
        product: found.product_code,
        revision: found.revision,
    });
    if !differences.is_empty() {
        return Err(BringUpError::IdentityMismatch {
            node: id,
            role,
            differences,
        });
    }
    log(format!(
        "{role} (node {id}): identity as the rig file's `[{role}.identity]` expects"
    ));
    Ok(())
}

/// Reads an optional VISIBLE_STRING (0x1008, 0x100A) and logs it: `None`, logged, when
/// the node has none or refuses it (an abort, or a segmented transfer it breaks); a
/// timeout or a failed bus is an error (the node answered the SDOs before).
#[allow(clippy::too_many_arguments)]
fn optional_string(
    bus: &mut dyn Bus,
    sdo: &SdoClient,
    id: u8,
    role: &str,
    addr: Address,
    what: &str,
    log: &mut dyn FnMut(String),
    other: &mut dyn FnMut(Incoming),
) -> Result<Option<String>, BringUpError> {
    let object = format!("{:#06x}", addr.index);
    match sdo.read_string(bus, id, addr, other) {
        Ok(text) => {
            log(format!("{role} (node {id}): {what} {object}: {text:?}"));
            Ok(Some(text))
        }
        Err(SdoError::Abort { code, .. }) => {
            log(format!(
                "{role} (node {id}): no {what} {object} (SDO abort {code}; the object is optional)"
            ));
            Ok(None)
        }
        Err(e @ SdoError::Protocol { .. }) => {
            log(format!(
                "{role} (node {id}): {what} {object} unreadable: {e}"
            ));
            Ok(None)
        }
        Err(e) => Err(e.into()),
    }
}

/// The deadline `ms` as written: in lockstep at least [`LOCKSTEP_RPDO_TIMEOUT_MS`].
fn deadline_ms(opts: &BringUpOptions, ms: u32) -> u32 {
    if opts.lockstep {
        ms.max(u32::from(LOCKSTEP_RPDO_TIMEOUT_MS))
    } else {
        ms
    }
}

/// One PDO to configure.
#[derive(Debug, Clone)]
struct PdoPlan {
    node: u8,
    role: &'static str,
    name: &'static str,
    comm: u16,
    map: u16,
    cob_id: u16,
    mapping: Vec<Mapped>,
}

/// The four PDOs of the rig, with its layout and the predefined connection set's COB-IDs.
fn pdos(rig: &Rig) -> [PdoPlan; 4] {
    let (d, e) = (rig.drive_id, rig.encoder_id);
    let plan = |node, role, name, comm, map, cob_id, mapping: &Vec<Mapped>| PdoPlan {
        node,
        role,
        name,
        comm,
        map,
        cob_id,
        mapping: mapping.clone(),
    };
    [
        plan(
            d,
            "drive",
            "TPDO1",
            od::tpdo_communication(1),
            od::tpdo_mapping(1),
            cob::tpdo1(d),
            &rig.pdo.drive_tpdo1,
        ),
        plan(
            d,
            "drive",
            "TPDO2",
            od::tpdo_communication(2),
            od::tpdo_mapping(2),
            cob::tpdo2(d),
            &rig.pdo.drive_tpdo2,
        ),
        plan(
            d,
            "drive",
            "RPDO1",
            od::rpdo_communication(1),
            od::rpdo_mapping(1),
            cob::rpdo1(d),
            &rig.pdo.drive_rpdo1,
        ),
        plan(
            e,
            "encoder",
            "TPDO1",
            od::tpdo_communication(1),
            od::tpdo_mapping(1),
            cob::tpdo1(e),
            &rig.pdo.encoder_tpdo1,
        ),
    ]
}

fn list(m: &[Mapped]) -> String {
    m.iter()
        .map(Mapped::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Configures one PDO by the CiA 301 sequence, then reads every entry back. A refused
/// write (SDO abort) ends the sequence: the PDO is re-enabled if it can be and accepted
/// when the read-back shows the wanted layout (a fixed mapping), refused otherwise.
fn configure_pdo(
    bus: &mut dyn Bus,
    sdo: &SdoClient,
    p: &PdoPlan,
    log: &mut dyn FnMut(String),
    other: &mut dyn FnMut(Incoming),
) -> Result<(), BringUpError> {
    let (node, comm, map) = (p.node, p.comm, p.map);
    let cob = Address {
        index: comm,
        sub: od::PDO_COB_ID,
    };
    let tt = Address {
        index: comm,
        sub: od::PDO_TRANSMISSION_TYPE,
    };
    let sub = |s: u8| Address { index: map, sub: s };
    let enabled = u32::from(p.cob_id);
    let mut writes: Vec<(Address, Value)> = vec![
        (cob, Value::u32(enabled | od::PDO_COB_ID_INVALID)),
        (sub(0), Value::u8(0)),
    ];
    for (i, m) in p.mapping.iter().enumerate() {
        writes.push((sub(i as u8 + 1), Value::u32(m.value())));
    }
    writes.push((sub(0), Value::u8(p.mapping.len() as u8)));
    writes.push((tt, Value::u8(od::TRANSMISSION_SYNC)));
    writes.push((cob, Value::u32(enabled)));
    let mut refused = None;
    for (a, v) in writes {
        match sdo.write(bus, node, a, v, other) {
            Ok(()) => {}
            Err(SdoError::Abort { code, .. }) => {
                refused = Some((a, code));
                break;
            }
            Err(e) => return Err(e.into()),
        }
    }
    if refused.is_some() {
        // The sequence may have stopped with the PDO disabled: enable it again, so that a
        // drive whose mapping is fixed but right runs.
        let _ = sdo.write(bus, node, cob, Value::u32(enabled), other);
    }
    // Read back every entry.
    let read = |bus: &mut dyn Bus,
                other: &mut dyn FnMut(Incoming),
                a: Address|
     -> Result<Result<u32, AbortCode>, SdoError> {
        match sdo.read(bus, node, a, other) {
            Ok(v) => Ok(Ok(v.as_u32())),
            Err(SdoError::Abort { code, .. }) => Ok(Err(code)),
            Err(e) => Err(e),
        }
    };
    let found_cob = read(bus, other, cob)?;
    let found_tt = read(bus, other, tt)?;
    let count = read(bus, other, sub(0))?;
    let mut found = Vec::new();
    if let Ok(n) = count {
        for s in 1..=n.min(64) as u8 {
            match read(bus, other, sub(s))? {
                Ok(v) => found.push(Mapped::from_value(v)),
                Err(_) => break,
            }
        }
    }
    // Bit 30 of a COB-ID entry (RTR not allowed) is the device's to set: not compared.
    let cob_matches = found_cob.is_ok_and(|c| c & !(1 << 30) == enabled);
    let ok = cob_matches
        && found_tt == Ok(u32::from(od::TRANSMISSION_SYNC))
        && count.is_ok()
        && found == p.mapping;
    let show = |r: Result<u32, AbortCode>| match r {
        Ok(v) => format!("{v:#x}"),
        Err(code) => format!("unreadable ({code})"),
    };
    if ok {
        match refused {
            None => log(format!(
                "{} (node {node}) {} on {:#05x}, synchronous: [{}], read back",
                p.role,
                p.name,
                p.cob_id,
                list(&p.mapping)
            )),
            Some((a, code)) => log(format!(
                "{} (node {node}) {}: the write of {:#06x}:{:02x} was refused ({code}), but the PDO already holds the wanted mapping [{}] on {:#05x}, synchronous: a fixed mapping, accepted",
                p.role,
                p.name,
                a.index,
                a.sub,
                list(&p.mapping),
                p.cob_id
            )),
        }
        return Ok(());
    }
    let why = match refused {
        Some((a, code)) => format!(
            "the write of {:#06x}:{:02x} was refused ({code})",
            a.index, a.sub
        ),
        None => "the writes were taken but read back otherwise".to_string(),
    };
    Err(BringUpError::PdoRefused(Box::new(PdoRefusal {
        node,
        role: p.role,
        pdo: p.name,
        comm,
        map,
        why,
        found_cob_id: show(found_cob),
        found_transmission: show(found_tt),
        found: match count {
            Ok(_) => list(&found),
            Err(code) => format!("count unreadable ({code})"),
        },
        wanted_cob_id: p.cob_id,
        wanted: list(&p.mapping),
    })))
}

/// Whether an abort says the object is not there (CiA 301 0x06020000, 0x06090011).
fn missing(code: AbortCode) -> bool {
    code == AbortCode::NO_OBJECT || code == AbortCode::NO_SUBINDEX
}

/// Writes one optional communication-loss object and reads it back: `Ok(false)` when the
/// drive lacks it and the rig does not require it.
#[allow(clippy::too_many_arguments)]
fn optional_write(
    bus: &mut dyn Bus,
    rig: &Rig,
    sdo: &SdoClient,
    obj: LossObject,
    addr: Address,
    value: Value,
    what: &'static str,
    other: &mut dyn FnMut(Incoming),
) -> Result<bool, BringUpError> {
    let node = rig.drive_id;
    match sdo.write(bus, node, addr, value, other) {
        Ok(()) => {}
        Err(SdoError::Abort { code, .. }) if missing(code) => {
            if rig.required.contains(&obj) {
                return Err(BringUpError::RequiredMissing {
                    node,
                    addr,
                    what,
                    key: obj.key(),
                    code,
                });
            }
            return Ok(false);
        }
        Err(e) => return Err(e.into()),
    }
    let read = sdo.read(bus, node, addr, other)?;
    let (wrote, got) = (value.as_u32(), read.as_u32());
    // Compare in the written width: a signed value reads back sign-extended.
    let mask = match value.bytes().len() {
        4 => u32::MAX,
        n => (1u32 << (8 * n)) - 1,
    };
    if wrote & mask != got & mask {
        return Err(BringUpError::ReadBack {
            node,
            role: "drive",
            addr,
            wrote,
            read: got,
            what: what.to_string(),
        });
    }
    Ok(true)
}

/// The drive's reaction to a lost master: 0x1016:01, 0x6007, 0x605A, 0x1400:05.
fn communication_loss(
    bus: &mut dyn Bus,
    rig: &Rig,
    opts: &BringUpOptions,
    log: &mut dyn FnMut(String),
    other: &mut dyn FnMut(Incoming),
) -> Result<(), BringUpError> {
    let sdo = &opts.sdo;
    let mut lacks = Vec::new();
    let mut have = Vec::new();
    if rig.drive_heartbeat_consumer_ms > 0 {
        let ms = deadline_ms(opts, rig.drive_heartbeat_consumer_ms.into()).min(0xFFFF);
        let v = u32::from(rig.master_id) << 16 | ms;
        let what = "consumer heartbeat time";
        if optional_write(
            bus,
            rig,
            sdo,
            LossObject::ConsumerHeartbeat,
            od::CONSUMER_HEARTBEAT_1,
            Value::u32(v),
            what,
            other,
        )? {
            log(format!(
                "drive consumer heartbeat 0x1016:01 = master node {} within {ms} ms",
                rig.master_id
            ));
            have.push(format!("the master's heartbeat within {ms} ms"));
        } else {
            lacks.push("0x1016:01 (consumer heartbeat)");
        }
    }
    let what = "abort connection option code: 3, quick stop";
    if optional_write(
        bus,
        rig,
        sdo,
        LossObject::AbortConnectionOption,
        od::ABORT_CONNECTION_OPTION,
        Value::from_bytes(&od::ABORT_CONNECTION_QUICK_STOP.to_le_bytes()).expect("2 bytes"),
        what,
        other,
    )? {
        log("drive abort connection option 0x6007 = 3: a lost master means a quick stop".into());
    } else {
        lacks.push("0x6007 (abort connection option; the drive's own default reaction applies)");
    }
    let what = "quick stop option code: 2, quick stop ramp then Switch on disabled";
    if optional_write(
        bus,
        rig,
        sdo,
        LossObject::QuickStopOption,
        od::QUICK_STOP_OPTION,
        Value::from_bytes(&od::QUICK_STOP_RAMP_THEN_DISABLED.to_le_bytes()).expect("2 bytes"),
        what,
        other,
    )? {
        log("drive quick stop option 0x605A = 2: quick stop ramp, then Switch on disabled".into());
    } else {
        lacks.push("0x605A (quick stop option; the drive's own default applies)");
    }
    if rig.drive_rpdo_timeout_ms > 0 {
        let ms = deadline_ms(opts, rig.drive_rpdo_timeout_ms.into()).min(0xFFFF) as u16;
        let what = "RPDO1 event timer: the RPDO deadline";
        if optional_write(
            bus,
            rig,
            sdo,
            LossObject::RpdoEventTimer,
            od::RPDO1_EVENT_TIMER_MS,
            Value::u16(ms),
            what,
            other,
        )? {
            log(format!("drive RPDO1 deadline 0x1400:05 = {ms} ms"));
            have.push(format!("RPDO1 within {ms} ms"));
        } else {
            lacks.push("0x1400:05 (RPDO deadline)");
        }
    }
    if !lacks.is_empty() {
        let remains = if have.is_empty() {
            "none of its own: only this driver's supervision of the drive remains".to_string()
        } else {
            format!("the drive still watches {}", have.join(" and "))
        };
        log(format!(
            "drive (node {}) lacks {} (optional; the rig file can require them): {remains}",
            rig.drive_id,
            lacks.join(", ")
        ));
    }
    Ok(())
}

/// The rig file's `[[drive.sdo]]` writes, in order, each read back.
fn vendor_sdos(
    bus: &mut dyn Bus,
    rig: &Rig,
    opts: &BringUpOptions,
    log: &mut dyn FnMut(String),
    other: &mut dyn FnMut(Incoming),
) -> Result<(), BringUpError> {
    let node = rig.drive_id;
    for e in &rig.drive_sdo {
        let mask = if e.size == 4 {
            u32::MAX
        } else {
            (1u32 << (8 * u32::from(e.size))) - 1
        };
        let v = if e.deadline_ms {
            deadline_ms(opts, e.value).min(mask)
        } else {
            e.value
        };
        let value = Value::from_bytes(&v.to_le_bytes()[..usize::from(e.size)]).expect("1, 2 or 4");
        opts.sdo.write(bus, node, e.addr, value, other)?;
        let read = opts.sdo.read(bus, node, e.addr, other)?.as_u32() & mask;
        if read != v {
            return Err(BringUpError::ReadBack {
                node,
                role: "drive",
                addr: e.addr,
                wrote: v,
                read,
                what: "a `[[drive.sdo]]` entry of the rig file".into(),
            });
        }
        log(format!(
            "drive {:#06x}:{:02x} = {v} ({} bytes, from the rig file's [[drive.sdo]]), read back",
            e.addr.index, e.addr.sub, e.size
        ));
    }
    Ok(())
}

/// The SYNC frame of the rig (no counter).
pub fn sync_frame(rig: &Rig) -> Frame {
    Frame::new(rig.sync_cob_id, &[]).expect("checked COB-ID")
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;
    use std::sync::{Arc, Mutex};

    use sea_canopen::bus::{MemoryBus, MemoryEndpoint};
    use sea_canopen::sdo::{Request, Response};
    use sea_rig::VendorSdo;
    use vcan_sim::{SimConfig, SimThread, Simulator};

    use super::*;

    /// A master already on the bus (its SYNC, or its heartbeat alone) stops a second
    /// one before it sends anything; a quiet bus lets it go on.
    #[test]
    fn another_master_on_the_bus_is_found_before_the_nmt_reset() {
        let rig = Rig::default();
        let window = Duration::from_millis(300);
        for (frame, what) in [
            (sync_frame(&rig), "SYNC"),
            (
                NmtState::Operational.heartbeat(rig.master_id),
                "the master's heartbeat",
            ),
        ] {
            let (mut ours, mut other) = MemoryBus::pair();
            let sender = std::thread::spawn(move || {
                for _ in 0..20 {
                    let _ = other.send(&frame);
                    std::thread::sleep(Duration::from_millis(5));
                }
                other
            });
            let e = check_no_other_master(&mut ours, &rig, window, &mut |_| {}).unwrap_err();
            assert!(
                matches!(e, BringUpError::OtherMaster { cob_id } if cob_id == frame.id()),
                "{what}: {e}"
            );
            assert!(e.to_string().contains("nothing was sent"), "{e}");
            let mut other = sender.join().unwrap();
            let sent = other.recv(Duration::ZERO).unwrap();
            assert!(sent.is_none(), "the second master sent {sent:?}");
        }
        let (mut ours, _other) = MemoryBus::pair();
        check_no_other_master(&mut ours, &rig, Duration::from_millis(50), &mut |_| {})
            .expect("a quiet bus");
    }

    /// What a [`FakeDrive`] does with one object of node 1.
    #[derive(Debug, Clone, Copy)]
    enum Rule {
        /// Not there: every access aborts with this code.
        Missing(AbortCode),
        /// Writes abort with 0x06010002 (read-only: a fixed mapping); reads are answered
        /// with the value, or by the simulator when `None`.
        Fixed(Option<u32>),
        /// Writes are taken by the simulator, reads answered with this value.
        ReadsAs(u32),
    }

    /// The simulator's drive behind a filter that makes it another drive: objects it
    /// lacks, a fixed mapping, values that read back otherwise. Every SDO request to a
    /// node is logged, in order.
    struct FakeDrive {
        inner: MemoryEndpoint,
        rules: Vec<(Address, Rule)>,
        queued: VecDeque<Incoming>,
        log: Arc<Mutex<Vec<(u8, Request)>>>,
    }

    impl Bus for FakeDrive {
        fn send(&mut self, f: &Frame) -> Result<(), BusError> {
            if let Some(node) = f.id().checked_sub(0x600).filter(|n| (1..=0x7F).contains(n)) {
                let node = node as u8;
                if let Some(req) = Request::decode(f.data()) {
                    self.log.lock().unwrap().push((node, req));
                    let addr = match req {
                        Request::Download(a, _) | Request::Upload(a) => Some(a),
                        _ => None,
                    };
                    let rule = addr
                        .filter(|_| node == 1)
                        .and_then(|a| self.rules.iter().find(|(r, _)| *r == a))
                        .map(|(a, r)| (*a, *r));
                    let answer = match (rule, req) {
                        (Some((a, Rule::Missing(code))), _) => Some(Response::Abort(a, code)),
                        (Some((a, Rule::Fixed(_))), Request::Download(..)) => {
                            Some(Response::Abort(a, AbortCode::READ_ONLY))
                        }
                        (
                            Some((a, Rule::Fixed(Some(v)) | Rule::ReadsAs(v))),
                            Request::Upload(_),
                        ) => Some(Response::Uploaded(a, Value::u32(v))),
                        _ => None,
                    };
                    if let Some(r) = answer {
                        self.queued.push_back(Incoming::Frame(r.frame(node)));
                        return Ok(());
                    }
                }
            }
            self.inner.send(f)
        }
        fn recv(&mut self, timeout: Duration) -> Result<Option<Incoming>, BusError> {
            match self.queued.pop_front() {
                Some(i) => Ok(Some(i)),
                None => self.inner.recv(timeout),
            }
        }
        fn name(&self) -> &str {
            "fake-drive"
        }
    }

    struct Run {
        result: Result<Operational, BringUpError>,
        log: Vec<String>,
        sdo: Vec<(u8, Request)>,
    }

    fn run(rig: &Rig, rules: Vec<(Address, Rule)>, lockstep: bool) -> Run {
        let (driver_end, sim_end) = MemoryBus::pair();
        let sim = Simulator::new(
            Box::new(sim_end),
            SimConfig {
                rig: rig.clone(),
                ..SimConfig::default()
            },
        )
        .unwrap();
        let sim = SimThread::spawn(sim, "vcan-sim").unwrap();
        let sdo = Arc::new(Mutex::new(Vec::new()));
        let mut bus = FakeDrive {
            inner: driver_end,
            rules,
            queued: VecDeque::new(),
            log: sdo.clone(),
        };
        let opts = BringUpOptions {
            lockstep,
            ..BringUpOptions::default()
        };
        let mut log = Vec::new();
        let result = bring_up(&mut bus, rig, &opts, &mut |l| log.push(l), &mut |_| {});
        drop(bus);
        sim.stop().unwrap();
        let sdo = std::mem::take(&mut *sdo.lock().unwrap());
        Run { result, log, sdo }
    }

    fn at(index: u16, sub: u8) -> Address {
        Address { index, sub }
    }

    fn writes(sdo: &[(u8, Request)]) -> Vec<(u8, Address, u32)> {
        sdo.iter()
            .filter_map(|(n, r)| match r {
                Request::Download(a, v) => Some((*n, *a, v.as_u32())),
                _ => None,
            })
            .collect()
    }

    /// The CiA 301 sequence of one PDO, as the driver must write it.
    fn pdo_sequence(node: u8, comm: u16, map: u16, cob: u32, m: &[u32]) -> Vec<(u8, Address, u32)> {
        let mut v = vec![
            (node, at(comm, 1), cob | 0x8000_0000),
            (node, at(map, 0), 0),
        ];
        for (i, e) in m.iter().enumerate() {
            v.push((node, at(map, i as u8 + 1), *e));
        }
        v.push((node, at(map, 0), m.len() as u32));
        v.push((node, at(comm, 2), 1));
        v.push((node, at(comm, 1), cob));
        v
    }

    #[test]
    fn the_standard_sequence_against_the_simulator_in_order_with_read_back() {
        let rig = Rig::default();
        let r = run(&rig, vec![], false);
        let up = r.result.unwrap();
        assert_eq!((up.drive.id, up.encoder.id), (1, 2));
        let mut want = vec![
            (1, od::PRODUCER_HEARTBEAT_MS, 100),
            (2, od::PRODUCER_HEARTBEAT_MS, 100),
        ];
        want.extend(pdo_sequence(
            1,
            0x1800,
            0x1A00,
            0x181,
            &[0x6041_0010, 0x6064_0020],
        ));
        want.extend(pdo_sequence(1, 0x1801, 0x1A01, 0x281, &[0x606C_0020]));
        want.extend(pdo_sequence(
            1,
            0x1400,
            0x1600,
            0x201,
            &[0x6040_0010, 0x60FF_0020],
        ));
        want.extend(pdo_sequence(2, 0x1800, 0x1A00, 0x182, &[0x6004_0020]));
        want.extend([
            (1, od::MODES_OF_OPERATION, 9),
            (1, od::QUICK_STOP_DECELERATION, 500_000),
            (1, od::CONSUMER_HEARTBEAT_1, 0x007F_0096),
            (1, od::ABORT_CONNECTION_OPTION, 3),
            (1, od::QUICK_STOP_OPTION, 2),
            (1, od::RPDO1_EVENT_TIMER_MS, 20),
        ]);
        assert_eq!(
            writes(&r.sdo),
            want,
            "every SDO the driver writes, in order"
        );
        assert!(
            !writes(&r.sdo).iter().any(|(_, a, _)| a.index == 0x2000),
            "the default rig writes no vendor object"
        );
        // Every PDO entry is read back after its sequence.
        let reads: Vec<(u8, Address)> = r
            .sdo
            .iter()
            .filter_map(|(n, q)| match q {
                Request::Upload(a) => Some((*n, *a)),
                _ => None,
            })
            .collect();
        for (node, comm, map, n) in [
            (1, 0x1800, 0x1A00, 2),
            (1, 0x1801, 0x1A01, 1),
            (1, 0x1400, 0x1600, 2),
            (2, 0x1800, 0x1A00, 1),
        ] {
            let mut entries = vec![(node, at(comm, 1)), (node, at(comm, 2)), (node, at(map, 0))];
            entries.extend((1..=n).map(|s| (node, at(map, s))));
            for e in entries {
                assert!(reads.contains(&e), "{e:x?} not read back");
            }
        }
        // And the communication-loss objects are read back after their writes.
        for a in [
            od::CONSUMER_HEARTBEAT_1,
            od::ABORT_CONNECTION_OPTION,
            od::QUICK_STOP_OPTION,
            od::RPDO1_EVENT_TIMER_MS,
        ] {
            assert!(reads.contains(&(1, a)), "{a:x?} not read back");
        }
        assert!(
            r.log.iter().any(|l| l == "drive (node 1) TPDO1 on 0x181, synchronous: [0x6041:00 (16 bits), 0x6064:00 (32 bits)], read back"),
            "{:#?}",
            r.log
        );
        assert!(!r.log.iter().any(|l| l.contains("lacks")), "{:#?}", r.log);
    }

    /// The simulator's rig file states the simulator's identity; the simulated drive
    /// answering another product code (0x0999) is refused before any SDO write: no
    /// heartbeat, no PDO configured, nothing of either node touched.
    #[test]
    fn an_identity_mismatch_is_refused_before_anything_is_written() {
        let rig = vcan_sim::rig();
        let r = run(&rig, vec![(od::PRODUCT_CODE, Rule::ReadsAs(0x0999))], false);
        let e = r.result.unwrap_err();
        assert!(
            matches!(&e, BringUpError::IdentityMismatch { node: 1, role: "drive", differences } if differences.len() == 1),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            "the drive (node 1) is not the device the rig file expects: 0x1018:02 product code is 0x00000999 where `product` expects 0x00000402; nothing was configured. Is `[drive] node_id` right (another device may have this id)? If this is the right device, correct `[drive.identity]` in the rig file"
        );
        assert_eq!(writes(&r.sdo), vec![], "no SDO write at all");
        assert!(
            !r.sdo.iter().any(|(_, q)| matches!(
                q,
                Request::Download(a, _) | Request::DownloadInitiate(a, _)
                    if (0x1400..=0x1BFF).contains(&a.index)
            )),
            "no PDO-configuring write"
        );
        assert!(!r.log.iter().any(|l| l.starts_with("NMT start")));
        // Both nodes' device type and identity were read first.
        for node in [1, 2] {
            for a in [
                od::DEVICE_TYPE,
                od::VENDOR_ID,
                od::PRODUCT_CODE,
                od::REVISION,
            ] {
                assert!(
                    r.sdo.contains(&(node, Request::Upload(a))),
                    "{a:x?} of node {node} not read"
                );
            }
        }
        // The same rig with the simulator's own answers comes up, and says so.
        let r = run(&rig, vec![], false);
        r.result.unwrap();
        assert!(
            r.log
                .iter()
                .any(|l| l
                    == "drive (node 1): identity as the rig file's `[drive.identity]` expects"),
            "{:#?}",
            r.log
        );
        // Another device type is named with both values.
        let r = run(
            &rig,
            vec![(od::DEVICE_TYPE, Rule::ReadsAs(0x0002_0191))],
            false,
        );
        let e = r.result.unwrap_err().to_string();
        assert!(
            e.contains("0x1000 device type is 0x00020191 where `device_type` expects 0x00020192"),
            "{e}"
        );
    }

    /// The device name 0x1008 (28 bytes: a segmented upload through the filter, to the
    /// simulator) and the software version 0x100A are read and logged, and carried in
    /// `Operational`; a node without them is logged and comes up.
    #[test]
    fn the_device_name_and_software_version_are_read_and_logged() {
        let rig = Rig::default();
        let r = run(&rig, vec![], false);
        let up = r.result.unwrap();
        assert_eq!(
            up.drive.device_name.as_deref(),
            Some("vcan-sim SEA drive (CiA 402)")
        );
        assert_eq!(
            up.encoder.device_name.as_deref(),
            Some("vcan-sim SEA handle encoder (CiA 406)")
        );
        assert!(
            up.drive
                .software_version
                .as_deref()
                .unwrap()
                .starts_with("vcan-sim ")
        );
        assert!(
            r.log.iter().any(
                |l| l == "drive (node 1): device name 0x1008: \"vcan-sim SEA drive (CiA 402)\""
            ),
            "{:#?}",
            r.log
        );
        assert!(
            r.sdo
                .iter()
                .any(|(n, q)| *n == 1 && matches!(q, Request::UploadSegment { toggle: true })),
            "segmented"
        );
        let r = run(
            &rig,
            vec![(DEVICE_NAME, Rule::Missing(AbortCode::NO_OBJECT))],
            false,
        );
        let up = r.result.unwrap();
        assert_eq!(up.drive.device_name, None);
        assert!(
            r.log.iter().any(|l| l
                == "drive (node 1): no device name 0x1008 (SDO abort 0x06020000 (object does not exist in the object dictionary); the object is optional)"),
            "{:#?}",
            r.log
        );
    }

    #[test]
    fn lockstep_stretches_every_deadline_and_vendor_sdos_are_written_and_read_back() {
        let rig = Rig {
            drive_sdo: vec![
                VendorSdo {
                    addr: od::RPDO_TIMEOUT_MS,
                    size: 2,
                    value: 20,
                    deadline_ms: true,
                },
                VendorSdo {
                    addr: od::RPDO_TIMEOUT_MS,
                    size: 2,
                    value: 30,
                    deadline_ms: false,
                },
            ],
            ..Rig::default()
        };
        let r = run(&rig, vec![], true);
        r.result.unwrap();
        let w = writes(&r.sdo);
        let tail: Vec<_> = w[w.len() - 5..].to_vec();
        assert_eq!(
            tail,
            vec![
                (1, od::ABORT_CONNECTION_OPTION, 3),
                (1, od::QUICK_STOP_OPTION, 2),
                (1, od::RPDO1_EVENT_TIMER_MS, 5000),
                (1, od::RPDO_TIMEOUT_MS, 5000),
                (1, od::RPDO_TIMEOUT_MS, 30),
            ],
            "deadlines at 5 s in lockstep; the vendor entries last, in order"
        );
        assert!(w.contains(&(1, od::CONSUMER_HEARTBEAT_1, 0x007F_1388)));
        assert!(
            r.log.iter().any(|l| l
                == "drive 0x2000:00 = 30 (2 bytes, from the rig file's [[drive.sdo]]), read back"),
            "{:#?}",
            r.log
        );
        // A vendor value that reads back otherwise is a refusal naming the object.
        let r = run(&rig, vec![(od::RPDO_TIMEOUT_MS, Rule::ReadsAs(7))], false);
        let e = r.result.unwrap_err().to_string();
        assert!(
            e.contains("node 1) reads back 0x2000:00 as 0x7 after 0x14 was written (a `[[drive.sdo]]` entry"),
            "{e}"
        );
    }

    #[test]
    fn a_drive_without_the_optional_objects_comes_up_and_says_what_remains() {
        let rig = Rig::default();
        let r = run(
            &rig,
            vec![
                (
                    od::RPDO1_EVENT_TIMER_MS,
                    Rule::Missing(AbortCode::NO_SUBINDEX),
                ),
                (
                    od::ABORT_CONNECTION_OPTION,
                    Rule::Missing(AbortCode::NO_OBJECT),
                ),
            ],
            false,
        );
        r.result.unwrap();
        let line = r
            .log
            .iter()
            .find(|l| l.contains("lacks"))
            .expect("a log line");
        assert_eq!(
            line,
            "drive (node 1) lacks 0x6007 (abort connection option; the drive's own default reaction applies), 0x1400:05 (RPDO deadline) (optional; the rig file can require them): the drive still watches the master's heartbeat within 150 ms"
        );
        assert!(
            r.log.last().unwrap().starts_with("NMT start"),
            "{:#?}",
            r.log
        );
        // Without the consumer heartbeat too, nothing of the drive's own remains.
        let r = run(
            &rig,
            vec![
                (
                    od::RPDO1_EVENT_TIMER_MS,
                    Rule::Missing(AbortCode::NO_SUBINDEX),
                ),
                (
                    od::CONSUMER_HEARTBEAT_1,
                    Rule::Missing(AbortCode::NO_OBJECT),
                ),
            ],
            false,
        );
        r.result.unwrap();
        assert!(
            r.log.iter().any(
                |l| l.contains("lacks 0x1016:01 (consumer heartbeat), 0x1400:05")
                    && l.ends_with(
                        "none of its own: only this driver's supervision of the drive remains"
                    )
            ),
            "{:#?}",
            r.log
        );
    }

    #[test]
    fn a_required_object_that_is_missing_is_a_refusal() {
        let rig = Rig {
            required: vec![LossObject::RpdoEventTimer],
            ..Rig::default()
        };
        let r = run(
            &rig,
            vec![(
                od::RPDO1_EVENT_TIMER_MS,
                Rule::Missing(AbortCode::NO_SUBINDEX),
            )],
            false,
        );
        let e = r.result.unwrap_err();
        assert!(
            matches!(e, BringUpError::RequiredMissing { node: 1, .. }),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            "the drive (node 1) has no 0x1400:05 (RPDO1 event timer: the RPDO deadline): SDO abort 0x06090011 (sub-index does not exist); the rig file requires it (`[drive] required` lists `rpdo_event_timer`)"
        );
        assert!(!r.log.iter().any(|l| l.starts_with("NMT start")));
        // An abort other than "not there" is a refusal even for an optional object.
        let r = run(
            &Rig::default(),
            vec![(
                od::QUICK_STOP_OPTION,
                Rule::Missing(AbortCode::INVALID_VALUE),
            )],
            false,
        );
        let e = r.result.unwrap_err().to_string();
        assert!(e.contains("0x605a:00 aborted: 0x06090030"), "{e}");
    }

    #[test]
    fn a_fixed_mapping_is_accepted_when_it_is_the_wanted_one_and_refused_otherwise() {
        let rig = Rig::default();
        // TPDO2 fixed: every write to its records aborts; the simulator holds the wanted
        // mapping and COB-ID.
        let fixed: Vec<(Address, Rule)> = [0x1801, 0x1A01]
            .into_iter()
            .flat_map(|i| (0..=2).map(move |s| (at(i, s), Rule::Fixed(None))))
            .collect();
        let r = run(&rig, fixed.clone(), false);
        r.result.unwrap();
        assert!(
            r.log.iter().any(|l| l == "drive (node 1) TPDO2: the write of 0x1801:01 was refused (0x06010002 (attempt to write a read-only object)), but the PDO already holds the wanted mapping [0x606c:00 (32 bits)] on 0x281, synchronous: a fixed mapping, accepted"),
            "{:#?}",
            r.log
        );
        // The same drive with 0x606C mapped as 16 bits: refused, naming node and object
        // and what it holds.
        let mut wrong = fixed;
        wrong.retain(|(a, _)| *a != at(0x1A01, 1));
        wrong.push((at(0x1A01, 1), Rule::Fixed(Some(0x606C_0010))));
        let r = run(&rig, wrong, false);
        let e = r.result.unwrap_err();
        assert!(
            matches!(&e, BringUpError::PdoRefused(p) if p.node == 1 && p.pdo == "TPDO2"),
            "{e:?}"
        );
        let e = e.to_string();
        assert!(
            e.starts_with("the drive (node 1) TPDO2 (0x1801 / 0x1a01) is not as the rig file asks: the write of 0x1801:01 was refused (0x06010002")
                && e.contains("it holds COB-ID 0x281, transmission type 0x1, mapping [0x606c:00 (16 bits)] where COB-ID 0x281, transmission type 1, mapping [0x606c:00 (32 bits)] are needed"),
            "{e}"
        );
    }
}
