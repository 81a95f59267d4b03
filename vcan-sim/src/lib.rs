//! `vcan-sim`: the rig's motor drive (CiA 402, node 1), handle encoder (CiA 406, node 2)
//! and physics on a CAN bus, so that `sea-driver` runs without hardware.
//!
//! The nodes are CANopen slaves of the driver (NMT master and SYNC producer): NMT,
//! expedited SDO over the object dictionaries of [`dictionary`] (the same ones the EDS
//! files under `vcan-sim/eds/` describe), heartbeats, EMCY and the rig's PDOs. The
//! physics is the paper's plant (Yu, Zou & Sun, MSSP 2019, eq. 15) split at the springs:
//! the drive's velocity loop `phi_m = V(s)/s (omega_d + d)` with
//! `V(s) = G1(s) (s + p) / Ks`, stepped by an exact zero-order hold once per SYNC, and the
//! spring torque `tau_h = Ks (phi_m - phi_h)` against a hand that is a motion source or
//! a passive arm ([`arm`]: mass, damping and stiffness to a moving reference, with the
//! energy the actuator delivers to it). The sensors are the rig file's
//! ([`sea_rig::Sensors`]).
//!
//! Like real drives, the simulated drive watches its master ([`watchdog`]: RPDO deadline
//! 0x1400:05 and its manufacturer-specific RPDO timeout 0x2000:00, consumer heartbeat
//! 0x1016:01, the reaction chosen by 0x6007 and 0x605A), and faults can be injected on the bus and in
//! the nodes ([`fault`]: `--fault`, [`SimHandle::inject`], the [`control`] socket).
#![deny(missing_docs)]

pub mod arm;
pub mod control;
pub mod dictionary;
pub mod drive;
pub mod eds;
pub mod encoder;
pub mod fault;
pub mod motion;
pub mod node;
pub mod physics;
pub mod sdo_server;
pub mod sim_thread;
pub mod simulator;
pub mod watchdog;

pub use arm::{Arm, HandReport, HandSecond};
pub use fault::{
    BusFault, Corruption, Injection, LeaveTo, NodeFault, ParseFaultError, ScheduledFault, Trigger,
};
pub use motion::{Disturbance, Motion, MotionError};
pub use node::NodeRole;
pub use sim_thread::SimThread;
pub use simulator::{SimConfig, SimError, SimHandle, SimSummary, Simulator};

/// The simulator's own rig file, `vcan-sim/rig.toml`: the paper's rig plus the
/// `[[drive.sdo]]` entry of the simulated drive's manufacturer-specific RPDO timeout
/// 0x2000:00.
pub const RIG_FILE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/rig.toml");

/// The rig of [`RIG_FILE`] (built in: it works where the sources are not), for tests and
/// runners that run the driver against this simulator.
///
/// # Panics
/// When the file does not parse: it is part of this crate's sources, and its test says so.
pub fn rig() -> sea_rig::Rig {
    sea_rig::Rig::from_text(std::path::Path::new(RIG_FILE), include_str!("../rig.toml"))
        .unwrap_or_else(|e| panic!("the simulator's rig file: {e}"))
}

#[cfg(test)]
mod tests {
    use sea_canopen::od;
    use sea_canopen::sdo::Value;

    use crate::dictionary::Dictionary;
    use crate::node::Node;

    #[test]
    fn the_rig_file_writes_the_drive_s_vendor_rpdo_timeout_which_the_drive_takes() {
        let rig = super::rig();
        let on_disk = sea_rig::Rig::from_file(std::path::Path::new(super::RIG_FILE)).unwrap();
        assert_eq!(rig, on_disk, "the built-in copy is the file");
        assert_eq!(rig.drive_sdo.len(), 1);
        let e = rig.drive_sdo[0];
        assert_eq!(
            (e.addr, e.size, e.value, e.deadline_ms),
            (od::RPDO_TIMEOUT_MS, 2, 20, true)
        );
        // Otherwise the paper's rig: the layout and standard objects of the default, and
        // the identity the simulated nodes report.
        assert_eq!(
            sea_rig::Rig {
                drive_sdo: Vec::new(),
                identity: sea_rig::PerNode::default(),
                ..rig.clone()
            },
            sea_rig::Rig::default()
        );
        // The simulated drive takes the write as the SDO server serves it.
        let mut n = Node::new(rig.drive_id, Dictionary::drive(&rig));
        n.boot(std::time::Instant::now());
        let req = sea_canopen::sdo::Request::Download(e.addr, Value::u16(e.value as u16)).frame(1);
        let (_, served) = n.sdo(req.data(), |_, _, _| Ok(())).unwrap();
        assert_eq!(served.abort(), None);
        assert_eq!(n.od.get(od::RPDO_TIMEOUT_MS), Some(20));
    }

    /// The identity the rig file states is what the dictionaries answer at 0x1000 and
    /// 0x1018:01-03, every key of it written.
    #[test]
    fn the_rig_file_states_the_identity_the_nodes_answer() {
        let rig = super::rig();
        for (expected, od) in [
            (rig.identity.drive, Dictionary::drive(&rig)),
            (rig.identity.encoder, Dictionary::encoder(&rig)),
        ] {
            let read = |a| od.read(a).map(|v| v.as_u32()).ok();
            assert_eq!(expected.device_type, read(od::DEVICE_TYPE));
            assert_eq!(expected.vendor, read(od::VENDOR_ID));
            assert_eq!(expected.product, read(od::PRODUCT_CODE));
            assert_eq!(expected.revision, read(od::REVISION));
        }
    }
}
