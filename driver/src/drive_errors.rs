//! The drive's own account of a fault, read over SDO after the control loop has
//! stopped: its error code 0x603F (CiA 402) and the pre-defined error field 0x1003
//! (CiA 301: the number of errors at sub-index 0, the newest at 1). The loop itself
//! only sees the EMCY; this blocks and allocates, so it runs on the service's side once
//! the loop has ended, never inside it.

use std::fmt;

use sea_canopen::bus::{Bus, Incoming};
use sea_canopen::emcy::Emcy;
use sea_canopen::od::Address;
use sea_canopen::sdo::{AbortCode, SdoClient, SdoError};
use serde::Serialize;

/// 0x603F error code (CiA 402, UNSIGNED16): the code of the drive's last fault.
pub const ERROR_CODE: Address = Address {
    index: 0x603F,
    sub: 0,
};
/// 0x1003 pre-defined error field (CiA 301, ARRAY of UNSIGNED32).
pub const ERROR_HISTORY: u16 = 0x1003;
/// The most history entries read (CiA 301 allows 254; drives keep a few).
pub const MAX_HISTORY: u8 = 16;

/// One entry of a CiA 301 error field: the error code (bits 0-15) and the
/// manufacturer-specific additional information (bits 16-31).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ErrorEntry {
    /// The error code, as an EMCY carries it.
    pub code: u16,
    /// The manufacturer-specific bits 16-31.
    pub info: u16,
}

impl ErrorEntry {
    /// An entry of 0x1003.
    pub fn from_u32(v: u32) -> Self {
        Self {
            code: (v & 0xFFFF) as u16,
            info: (v >> 16) as u16,
        }
    }

    /// The code's meaning (CiA 301 table 21, or this rig's codes).
    pub fn description(&self) -> &'static str {
        code_description(self.code)
    }
}

fn code_description(code: u16) -> &'static str {
    Emcy {
        code,
        register: 0,
        vendor: [0; 5],
    }
    .description()
}

impl fmt::Display for ErrorEntry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:#06x} ({})", self.code, self.description())?;
        if self.info != 0 {
            write!(f, " info {:#06x}", self.info)?;
        }
        Ok(())
    }
}

/// What a drive says about its faults.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct DriveErrors {
    /// The drive's node id.
    pub node: u8,
    /// 0x603F, or why it could not be read (the object is optional in CiA 402's
    /// velocity modes).
    pub error_code: Result<u16, String>,
    /// 0x1003's entries, newest first, or why it could not be read (optional in
    /// CiA 301).
    pub history: Result<Vec<ErrorEntry>, String>,
}

impl fmt::Display for DriveErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "drive (node {}): ", self.node)?;
        match &self.error_code {
            Ok(c) => write!(f, "error code 0x603F = {c:#06x} ({})", code_description(*c))?,
            Err(why) => write!(f, "no error code 0x603F ({why})")?,
        }
        match &self.history {
            Ok(h) if h.is_empty() => write!(f, "; error history 0x1003 empty"),
            Ok(h) => write!(
                f,
                "; error history 0x1003, newest first: {}",
                h.iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            Err(why) => write!(f, "; no error history 0x1003 ({why})"),
        }
    }
}

/// An abort that says the object or the entry is not there.
fn absent(code: AbortCode) -> bool {
    code == AbortCode::NO_OBJECT || code == AbortCode::NO_SUBINDEX || code == AbortCode::NO_DATA
}

/// Reads 0x603F and 0x1003 from the drive `node` over SDO (expedited reads: both are
/// numbers). An object the drive lacks, or refuses, is noted in the result, not an
/// error; a bus that fails or a drive that does not answer is ([`SdoError`]: the
/// client has then aborted the transfer on the bus). Frames that are not the answers
/// (EMCY, heartbeats) go to `other`.
///
/// Call it after the control loop has ended and with the bus the loop used (or another
/// endpoint on the same interface), while the drive is still in NMT pre-operational or
/// operational: it blocks for up to the SDO timeout per object and allocates.
pub fn read_drive_errors(
    bus: &mut dyn Bus,
    sdo: &SdoClient,
    node: u8,
    other: &mut dyn FnMut(Incoming),
) -> Result<DriveErrors, SdoError> {
    let error_code = match sdo.read(bus, node, ERROR_CODE, other) {
        Ok(v) => Ok((v.as_u32() & 0xFFFF) as u16),
        Err(SdoError::Abort { code, .. }) => Err(format!("SDO abort {code}")),
        Err(e) => return Err(e),
    };
    let at = |sub| Address {
        index: ERROR_HISTORY,
        sub,
    };
    let history = match sdo.read(bus, node, at(0), other) {
        Ok(n) => {
            let n = (n.as_u32() as u8).min(MAX_HISTORY);
            let mut entries = Vec::with_capacity(usize::from(n));
            for sub in 1..=n {
                match sdo.read(bus, node, at(sub), other) {
                    Ok(v) => entries.push(ErrorEntry::from_u32(v.as_u32())),
                    Err(SdoError::Abort { code, .. }) if absent(code) => break,
                    Err(e) => return Err(e),
                }
            }
            Ok(entries)
        }
        Err(SdoError::Abort { code, .. }) => Err(format!("SDO abort {code}")),
        Err(e) => return Err(e),
    };
    Ok(DriveErrors {
        node,
        error_code,
        history,
    })
}

#[cfg(test)]
mod tests {
    use std::time::{Duration, Instant};

    use sea_canopen::bus::MemoryBus;
    use vcan_sim::fault::NodeFault;
    use vcan_sim::{SimConfig, SimThread, Simulator};

    use super::*;
    use crate::bringup::{BringUpOptions, bring_up};

    /// The simulator's drive, brought up, then faulted with 0x2310 (over-current):
    /// 0x603F reads 0x2310 and 0x1003 holds it, newest first.
    #[test]
    fn a_fault_s_code_is_read_from_0x603f_and_0x1003() {
        let rig = vcan_sim::rig();
        let (mut bus, sim_end) = MemoryBus::pair();
        let sim = Simulator::new(
            Box::new(sim_end),
            SimConfig {
                rig: rig.clone(),
                ..SimConfig::default()
            },
        )
        .unwrap();
        let handle = sim.handle();
        let sim = SimThread::spawn(sim, "vcan-sim").unwrap();
        bring_up(
            &mut bus,
            &rig,
            &BringUpOptions::default(),
            &mut |_| {},
            &mut |_| {},
        )
        .unwrap();
        let sdo = SdoClient::default();
        let before = read_drive_errors(&mut bus, &sdo, rig.drive_id, &mut |_| {}).unwrap();
        assert_eq!(before.error_code, Ok(0));
        assert_eq!(before.history, Ok(vec![]));
        assert!(handle.inject(NodeFault::DriveFault { code: 0x2310 }));
        // The EMCY announces the fault; the drive has recorded it by then.
        let deadline = Instant::now() + Duration::from_secs(2);
        loop {
            assert!(Instant::now() < deadline, "no EMCY");
            if let Some(Incoming::Frame(f)) = bus.recv(Duration::from_millis(50)).unwrap()
                && f.id() == sea_canopen::cob::emcy(rig.drive_id)
            {
                break;
            }
        }
        let after = read_drive_errors(&mut bus, &sdo, rig.drive_id, &mut |_| {}).unwrap();
        assert_eq!(after.error_code, Ok(0x2310));
        assert_eq!(
            after.history,
            Ok(vec![ErrorEntry {
                code: 0x2310,
                info: 0
            }])
        );
        assert_eq!(
            after.to_string(),
            "drive (node 1): error code 0x603F = 0x2310 (continuous over-current (device output side)); error history 0x1003, newest first: 0x2310 (continuous over-current (device output side))"
        );
        drop(bus);
        sim.stop().unwrap();
    }

    #[test]
    fn entries_keep_the_manufacturer_s_bits_apart() {
        let e = ErrorEntry::from_u32(0x0007_8611);
        assert_eq!((e.code, e.info), (0x8611, 7));
        assert_eq!(
            e.to_string(),
            "0x8611 (velocity following error) info 0x0007"
        );
    }
}
