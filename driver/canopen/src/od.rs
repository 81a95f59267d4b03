//! Object dictionary addresses used on this rig (CiA 301, CiA 402, CiA 406).

/// An object dictionary entry: index and sub-index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Address {
    /// Index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
}

const fn at(index: u16, sub: u8) -> Address {
    Address { index, sub }
}

/// 0x1000 device type (u32).
pub const DEVICE_TYPE: Address = at(0x1000, 0);
/// 0x1001 error register (u8).
pub const ERROR_REGISTER: Address = at(0x1001, 0);
/// 0x1016:01 consumer heartbeat time: node id << 16 | time in ms (u32).
pub const CONSUMER_HEARTBEAT_1: Address = at(0x1016, 1);
/// 0x1017 producer heartbeat time, ms (u16).
pub const PRODUCER_HEARTBEAT_MS: Address = at(0x1017, 0);
/// 0x1018:01 identity: vendor id (u32).
pub const VENDOR_ID: Address = at(0x1018, 1);
/// 0x1018:02 identity: product code (u32).
pub const PRODUCT_CODE: Address = at(0x1018, 2);
/// 0x1018:03 identity: revision number (u32).
pub const REVISION: Address = at(0x1018, 3);
/// 0x1018:04 identity: serial number (u32).
pub const SERIAL: Address = at(0x1018, 4);
/// 0x6040 controlword (u16).
pub const CONTROLWORD: Address = at(0x6040, 0);
/// 0x6041 statusword (u16).
pub const STATUSWORD: Address = at(0x6041, 0);
/// 0x6060 modes of operation (i8).
pub const MODES_OF_OPERATION: Address = at(0x6060, 0);
/// 0x6061 modes of operation display (i8).
pub const MODES_OF_OPERATION_DISPLAY: Address = at(0x6061, 0);
/// 0x6064 position actual value, increments (i32).
pub const POSITION_ACTUAL: Address = at(0x6064, 0);
/// 0x606C velocity actual value, rpm (i32).
pub const VELOCITY_ACTUAL: Address = at(0x606C, 0);
/// 0x6085 quick stop deceleration, in the drive's acceleration unit (here motor rpm/s) (u32).
pub const QUICK_STOP_DECELERATION: Address = at(0x6085, 0);
/// 0x60FF target velocity, rpm (i32).
pub const TARGET_VELOCITY: Address = at(0x60FF, 0);
/// 0x6004 (CiA 406) position value of the encoder, micrometres (i32).
pub const ENCODER_POSITION: Address = at(0x6004, 0);

/// 0x6007 abort connection option code (CiA 402-2, INTEGER16): what the drive does when
/// it loses its master (heartbeat, RPDO deadline); 3 = quick stop command.
pub const ABORT_CONNECTION_OPTION: Address = at(0x6007, 0);
/// 0x605A quick stop option code (CiA 402-2, INTEGER16): how a quick stop ends; 2 = slow
/// down on the quick stop ramp, then Switch on disabled.
pub const QUICK_STOP_OPTION: Address = at(0x605A, 0);

/// CiA 402-2 0x6007 value 3: on a lost connection, execute a quick stop.
pub const ABORT_CONNECTION_QUICK_STOP: i16 = 3;
/// CiA 402-2 0x605A value 2: slow down on the quick stop ramp (0x6085), then transit to
/// Switch on disabled.
pub const QUICK_STOP_RAMP_THEN_DISABLED: i16 = 2;

/// The communication parameter record of RPDO `n` (1-based; CiA 301 0x1400 + n - 1).
pub const fn rpdo_communication(n: u16) -> u16 {
    0x1400 + n - 1
}
/// The mapping parameter record of RPDO `n` (1-based; CiA 301 0x1600 + n - 1).
pub const fn rpdo_mapping(n: u16) -> u16 {
    0x1600 + n - 1
}
/// The communication parameter record of TPDO `n` (1-based; CiA 301 0x1800 + n - 1).
pub const fn tpdo_communication(n: u16) -> u16 {
    0x1800 + n - 1
}
/// The mapping parameter record of TPDO `n` (1-based; CiA 301 0x1A00 + n - 1).
pub const fn tpdo_mapping(n: u16) -> u16 {
    0x1A00 + n - 1
}
/// Sub-index 1 of a PDO communication record: the COB-ID (u32; bit 31 set: the PDO is
/// not valid, i.e. disabled).
pub const PDO_COB_ID: u8 = 1;
/// Sub-index 2 of a PDO communication record: the transmission type (u8; 1: synchronous,
/// every SYNC).
pub const PDO_TRANSMISSION_TYPE: u8 = 2;
/// Sub-index 5 of a PDO communication record: the event timer, ms (u16; 0: off). For an
/// RPDO (CiA 301 7.5.2.35) it is the deadline: no RPDO within it is an RPDO timeout.
pub const PDO_EVENT_TIMER: u8 = 5;
/// Bit 31 of a PDO COB-ID entry: the PDO does not exist / is not valid.
pub const PDO_COB_ID_INVALID: u32 = 1 << 31;
/// PDO transmission type 1: synchronous, every SYNC.
pub const TRANSMISSION_SYNC: u8 = 1;
/// 0x1400:05 RPDO1 event timer, ms (u16): the drive's deadline for RPDO1.
pub const RPDO1_EVENT_TIMER_MS: Address = at(0x1400, PDO_EVENT_TIMER);

/// An address in a PDO record.
pub const fn pdo_entry(index: u16, sub: u8) -> Address {
    at(index, sub)
}

/// 0x2000:00 RPDO timeout of the simulated drive, ms (u16; 0: off). Manufacturer-specific:
/// on another drive this index means something else or does not exist, so the driver
/// never writes it by itself: only a rig file's `[[drive.sdo]]` entry does (the
/// simulator's `vcan-sim/rig.toml`).
pub const RPDO_TIMEOUT_MS: Address = at(0x2000, 0);

/// CiA 402 mode 9: cyclic synchronous velocity.
pub const MODE_CSV: i8 = 9;
