//! The object dictionaries (CiA 301) of the simulated drive (CiA 402) and handle encoder
//! (CiA 406): every entry the SDO servers answer, with its data type, access and default
//! value. `vcan-sim/eds/drive.eds` and `encoder.eds` describe exactly these (a test
//! parses them and compares), so third-party CANopen tools can talk to the simulator.
//!
//! Identity (0x1018): the vendor id 0x00005EA0 is made up for the simulator (it is not
//! a CiA-assigned id); product codes 0x00000402 (drive) and 0x00000406 (encoder) name
//! the device profiles; revision 0x00010000; serial numbers 1 and 2. The simulator's
//! rig file `vcan-sim/rig.toml` states these, with the device types 0x1000, as the
//! identity the driver checks at start-up.
//!
//! Both nodes have a device name 0x1008 and a software version 0x100A longer than 4
//! bytes (VISIBLE_STRING: read by segmented SDO upload) and the pre-defined error field
//! 0x1003 (the EMCY codes sent, newest at sub-index 1); the drive has its error code
//! 0x603F (CiA 402) and a writable string 0x2001 for segmented downloads.

use std::collections::BTreeMap;

use sea_canopen::cob;
use sea_canopen::od::{self, Address};
use sea_canopen::pdo::Mapped;
use sea_canopen::sdo::{AbortCode, Value};
use sea_rig::Rig;

/// Vendor id 0x1018:01 of both simulated nodes (made up; not a CiA-assigned id).
pub const VENDOR_ID: u32 = 0x0000_5EA0;
/// Product code 0x1018:02 of the drive.
pub const DRIVE_PRODUCT: u32 = 0x0000_0402;
/// Product code 0x1018:02 of the encoder.
pub const ENCODER_PRODUCT: u32 = 0x0000_0406;
/// Revision 0x1018:03.
pub const REVISION: u32 = 0x0001_0000;
/// Device type 0x1000 of the drive: CiA 402, additional information 2 (servo drive).
pub const DRIVE_DEVICE_TYPE: u32 = 0x0002_0192;
/// Device type 0x1000 of the encoder: CiA 406, additional information 8 (absolute linear
/// encoder).
pub const ENCODER_DEVICE_TYPE: u32 = 0x0008_0196;
/// The default of the simulated drive's RPDO timeout 0x2000:00, ms: off, as the
/// default of the standard RPDO deadline 0x1400:05; a master sets either (the
/// simulator's rig file `vcan-sim/rig.toml` sets 0x2000 to 20 ms).
pub const DEFAULT_RPDO_TIMEOUT_MS: u16 = 0;
/// Device name 0x1008 of the drive (VISIBLE_STRING, 29 bytes: a segmented upload).
pub const DRIVE_NAME: &str = "vcan-sim SEA drive (CiA 402)";
/// Device name 0x1008 of the encoder.
pub const ENCODER_NAME: &str = "vcan-sim SEA handle encoder (CiA 406)";
/// Software version 0x100A of both nodes.
pub const SOFTWARE_VERSION: &str = concat!("vcan-sim ", env!("CARGO_PKG_VERSION"));
/// 0x1008 manufacturer device name (CiA 301, VISIBLE_STRING, const).
pub const DEVICE_NAME: Address = at(0x1008, 0);
/// 0x100A manufacturer software version (CiA 301, VISIBLE_STRING, const).
pub const SOFTWARE_VERSION_OBJECT: Address = at(0x100A, 0);
/// 0x1003 pre-defined error field (CiA 301, ARRAY of UNSIGNED32): sub-index 0 the
/// number of errors recorded (writing 0 clears them), 1 the newest.
pub const ERROR_HISTORY: u16 = 0x1003;
/// Entries of the error history 0x1003 (sub-indices 1..=8; older errors drop off).
pub const ERROR_HISTORY_ENTRIES: u8 = 8;
/// 0x603F error code of the drive (CiA 402, UNSIGNED16): the code of the last fault,
/// 0 after a fault reset.
pub const ERROR_CODE: Address = at(0x603F, 0);
/// 0x2001 "SDO test string" of the simulated drive (manufacturer-specific,
/// VISIBLE_STRING, rw, up to [`MAX_TEXT`] bytes): nothing reads it; it is there so that
/// a segmented download has an object to write. The driver never writes it.
pub const TEST_STRING: Address = at(0x2001, 0);
/// The longest string a writable VISIBLE_STRING entry takes, bytes (beyond: abort
/// 0x06070012).
pub const MAX_TEXT: usize = 64;

/// PDO transmission type 1: synchronous, every SYNC (0x1400:02, 0x180x:02).
pub const TRANSMISSION_SYNC: i64 = od::TRANSMISSION_SYNC as i64;
/// The mapping entries each PDO mapping record has (sub-indices 1..=8: eight objects of
/// 8 bits fill the 8 bytes of a PDO; CiA 301 allows up to 64).
pub const MAPPING_ENTRIES: u8 = 8;
/// The default of 0x6007 abort connection option code: 1, fault signal (CiA 402-2):
/// the drive's watchdogs end in Fault unless the master asks for another reaction.
pub const DEFAULT_ABORT_CONNECTION_OPTION: i64 = 1;
/// The default of 0x605A quick stop option code: 2, CiA 402's own default: slow down on
/// the quick stop ramp (0x6085), then Switch on disabled.
pub const DEFAULT_QUICK_STOP_OPTION: i64 = 2;

const MAPPED_NAMES: [&str; MAPPING_ENTRIES as usize] = [
    "Mapped object 1",
    "Mapped object 2",
    "Mapped object 3",
    "Mapped object 4",
    "Mapped object 5",
    "Mapped object 6",
    "Mapped object 7",
    "Mapped object 8",
];

/// Which way a PDO goes, seen from the device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoDirection {
    /// Received (0x1400.. / 0x1600..): mapped objects are written.
    Rpdo,
    /// Transmitted (0x1800.. / 0x1A00..): mapped objects are read.
    Tpdo,
}

/// What a PDO parameter index is (CiA 301 7.5.2.35..38).
fn pdo_record(index: u16) -> Option<(PdoDirection, bool)> {
    match index {
        0x1400..=0x15FF => Some((PdoDirection::Rpdo, false)),
        0x1600..=0x17FF => Some((PdoDirection::Rpdo, true)),
        0x1800..=0x19FF => Some((PdoDirection::Tpdo, false)),
        0x1A00..=0x1BFF => Some((PdoDirection::Tpdo, true)),
        _ => None,
    }
}

/// A CiA 301 basic data type (the codes of the EDS `DataType` key).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    /// INTEGER8 (0x0002).
    I8,
    /// INTEGER16 (0x0003).
    I16,
    /// INTEGER32 (0x0004).
    I32,
    /// UNSIGNED8 (0x0005).
    U8,
    /// UNSIGNED16 (0x0006).
    U16,
    /// UNSIGNED32 (0x0007).
    U32,
    /// VISIBLE_STRING (0x0009): text, of any length; never PDO-mapped. Its value is in
    /// [`Entry::text`], not in the integer default.
    VisibleString,
}

impl DataType {
    /// The CiA 301 data type index.
    pub fn code(self) -> u16 {
        match self {
            Self::I8 => 0x0002,
            Self::I16 => 0x0003,
            Self::I32 => 0x0004,
            Self::U8 => 0x0005,
            Self::U16 => 0x0006,
            Self::U32 => 0x0007,
            Self::VisibleString => 0x0009,
        }
    }

    /// The type with data type index `code`.
    pub fn from_code(code: u16) -> Option<Self> {
        [
            Self::I8,
            Self::I16,
            Self::I32,
            Self::U8,
            Self::U16,
            Self::U32,
            Self::VisibleString,
        ]
        .into_iter()
        .find(|t| t.code() == code)
    }

    /// Size in bytes (0 for a string: its length is its value's).
    pub fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 => 4,
            Self::VisibleString => 0,
        }
    }

    /// Whether the type is signed.
    pub fn signed(self) -> bool {
        matches!(self, Self::I8 | Self::I16 | Self::I32)
    }

    /// Decodes `size()` little-endian bytes (sign-extended for the signed types).
    fn decode(self, b: &[u8]) -> i64 {
        let mut raw = [0u8; 8];
        raw[..self.size()].copy_from_slice(&b[..self.size()]);
        let u = u64::from_le_bytes(raw);
        if self.signed() {
            let shift = 64 - 8 * self.size() as u32;
            ((u << shift) as i64) >> shift
        } else {
            u as i64
        }
    }

    /// Encodes a value (truncated to the type's width; a number type).
    fn encode(self, v: i64) -> Value {
        Value::from_bytes(&v.to_le_bytes()[..self.size().max(1)]).expect("1..=4 bytes")
    }
}

/// Access of an entry (the EDS `AccessType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Read-only, the device may change it (live values, PDO parameters).
    Ro,
    /// Read and write.
    Rw,
    /// Read-only and constant.
    Const,
}

impl Access {
    /// The EDS spelling.
    pub fn eds(self) -> &'static str {
        match self {
            Self::Ro => "ro",
            Self::Rw => "rw",
            Self::Const => "const",
        }
    }

    /// From the EDS spelling.
    pub fn from_eds(s: &str) -> Option<Self> {
        match s.to_ascii_lowercase().as_str() {
            "ro" => Some(Self::Ro),
            "rw" => Some(Self::Rw),
            "const" => Some(Self::Const),
            _ => None,
        }
    }
}

/// Whether an object is a single variable or has sub-indices (CiA 301 object codes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectKind {
    /// VAR (0x7): one entry at sub-index 0.
    Var,
    /// ARRAY (0x8): sub-index 0 is the highest sub-index, then entries of one type.
    Array,
    /// RECORD (0x9): sub-index 0 is the highest sub-index, then entries.
    Record,
}

impl ObjectKind {
    /// The EDS `ObjectType` code.
    pub fn code(self) -> u8 {
        match self {
            Self::Var => 0x7,
            Self::Array => 0x8,
            Self::Record => 0x9,
        }
    }
}

/// One entry (index, sub-index) of the dictionary.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    /// Index and sub-index.
    pub addr: Address,
    /// The EDS `ParameterName`.
    pub name: &'static str,
    /// Data type.
    pub data_type: DataType,
    /// Access.
    pub access: Access,
    /// Whether it can be mapped to a PDO.
    pub pdo_mappable: bool,
    /// Default value (after boot).
    pub default: i64,
    /// Whether the EDS writes the default as `$NODEID+...` (COB-IDs of the PDOs).
    pub node_relative: bool,
    /// The default of a [`DataType::VisibleString`] entry (`None` for numbers).
    pub text: Option<&'static str>,
}

/// An object: a variable, or an array or record of entries.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Index.
    pub index: u16,
    /// The EDS `ParameterName`.
    pub name: &'static str,
    /// Variable, array or record.
    pub kind: ObjectKind,
    /// Its entries, by sub-index (sub-index 0 first).
    pub entries: Vec<Entry>,
}

/// An object dictionary with its current values.
#[derive(Debug, Clone)]
pub struct Dictionary {
    node_id: u8,
    objects: Vec<Object>,
    values: BTreeMap<Address, i64>,
    /// The current values of the VISIBLE_STRING entries.
    texts: BTreeMap<Address, Vec<u8>>,
}

/// Builds the objects of a dictionary.
struct Builder {
    node_id: u8,
    objects: Vec<Object>,
}

const fn at(index: u16, sub: u8) -> Address {
    Address { index, sub }
}

impl Builder {
    fn var(
        &mut self,
        a: Address,
        name: &'static str,
        t: DataType,
        access: Access,
        pdo: bool,
        default: i64,
    ) {
        self.objects.push(Object {
            index: a.index,
            name,
            kind: ObjectKind::Var,
            entries: vec![Entry {
                addr: a,
                name,
                data_type: t,
                access,
                pdo_mappable: pdo,
                default,
                node_relative: false,
                text: None,
            }],
        });
    }

    /// A VISIBLE_STRING variable.
    fn text(&mut self, a: Address, name: &'static str, access: Access, default: &'static str) {
        self.var(a, name, DataType::VisibleString, access, false, 0);
        let e = &mut self.objects.last_mut().expect("just pushed").entries[0];
        e.text = Some(default);
    }

    /// A record or array: sub-index 0 (highest sub-index, u8) is added.
    fn compound(
        &mut self,
        index: u16,
        name: &'static str,
        kind: ObjectKind,
        sub0: Access,
        subs: Vec<(&'static str, DataType, Access, i64, bool)>,
    ) {
        let mut entries = vec![Entry {
            addr: at(index, 0),
            name: "Highest sub-index supported",
            data_type: DataType::U8,
            access: sub0,
            pdo_mappable: false,
            default: subs.len() as i64,
            node_relative: false,
            text: None,
        }];
        for (i, (sub_name, t, access, default, node_relative)) in subs.into_iter().enumerate() {
            entries.push(Entry {
                addr: at(index, i as u8 + 1),
                name: sub_name,
                data_type: t,
                access,
                pdo_mappable: false,
                default: if node_relative {
                    default + i64::from(self.node_id)
                } else {
                    default
                },
                node_relative,
                text: None,
            });
        }
        self.objects.push(Object {
            index,
            name,
            kind,
            entries,
        });
    }

    /// A record with explicit sub-indices (gaps allowed) and a given sub-index 0.
    fn record_at(
        &mut self,
        index: u16,
        name: &'static str,
        sub0: (&'static str, Access, i64),
        subs: Vec<(u8, &'static str, DataType, Access, i64, bool)>,
    ) {
        let mut entries = vec![Entry {
            addr: at(index, 0),
            name: sub0.0,
            data_type: DataType::U8,
            access: sub0.1,
            pdo_mappable: false,
            default: sub0.2,
            node_relative: false,
            text: None,
        }];
        for (sub, sub_name, t, access, default, node_relative) in subs {
            entries.push(Entry {
                addr: at(index, sub),
                name: sub_name,
                data_type: t,
                access,
                pdo_mappable: false,
                default: if node_relative {
                    default + i64::from(self.node_id)
                } else {
                    default
                },
                node_relative,
                text: None,
            });
        }
        self.objects.push(Object {
            index,
            name,
            kind: ObjectKind::Record,
            entries,
        });
    }

    /// A PDO's communication record (COB-ID, transmission type; an RPDO also its event
    /// timer, sub-index 5) and mapping record (count and [`MAPPING_ENTRIES`] entries),
    /// all writable by the CiA 301 rules of [`Dictionary::check_pdo_write`].
    fn pdo(
        &mut self,
        dir: PdoDirection,
        n: u16,
        cob_base: u16,
        mapping: &[(Address, DataType)],
        names: (&'static str, &'static str),
    ) {
        use Access::*;
        use DataType::*;
        let (comm, map) = match dir {
            PdoDirection::Rpdo => (od::rpdo_communication(n), od::rpdo_mapping(n)),
            PdoDirection::Tpdo => (od::tpdo_communication(n), od::tpdo_mapping(n)),
        };
        let mut subs = vec![
            (od::PDO_COB_ID, "COB-ID", U32, Rw, i64::from(cob_base), true),
            (
                od::PDO_TRANSMISSION_TYPE,
                "Transmission type",
                U8,
                Rw,
                TRANSMISSION_SYNC,
                false,
            ),
        ];
        if dir == PdoDirection::Rpdo {
            subs.push((od::PDO_EVENT_TIMER, "Event timer", U16, Rw, 0, false));
        }
        let highest = i64::from(subs.last().expect("two or three").0);
        self.record_at(
            comm,
            names.0,
            ("Highest sub-index supported", Const, highest),
            subs,
        );
        let subs = MAPPED_NAMES
            .iter()
            .enumerate()
            .map(|(i, name)| {
                let v = mapping.get(i).map_or(0, |(a, t)| mapping_value(*a, *t));
                (i as u8 + 1, *name, U32, Rw, v, false)
            })
            .collect();
        self.record_at(
            map,
            names.1,
            ("Number of mapped objects", Rw, mapping.len() as i64),
            subs,
        );
    }

    fn communication(&mut self, device_type: u32, product: u32, name: &'static str) {
        use Access::*;
        use DataType::*;
        self.text(DEVICE_NAME, "Manufacturer device name", Const, name);
        self.text(
            SOFTWARE_VERSION_OBJECT,
            "Manufacturer software version",
            Const,
            SOFTWARE_VERSION,
        );
        let history = (1..=ERROR_HISTORY_ENTRIES)
            .map(|_| ("Standard error field", U32, Ro, 0, false))
            .collect();
        self.compound(
            ERROR_HISTORY,
            "Pre-defined error field",
            ObjectKind::Array,
            Rw,
            history,
        );
        // No error recorded at boot: the count is 0, not the number of entries.
        self.objects.last_mut().expect("just pushed").entries[0].default = 0;
        self.objects.last_mut().expect("just pushed").entries[0].name = "Number of errors";
        self.var(
            od::DEVICE_TYPE,
            "Device type",
            U32,
            Const,
            false,
            device_type.into(),
        );
        self.var(od::ERROR_REGISTER, "Error register", U8, Ro, false, 0);
        self.var(
            od::PRODUCER_HEARTBEAT_MS,
            "Producer heartbeat time",
            U16,
            Rw,
            false,
            0,
        );
        let serial = i64::from(self.node_id);
        self.compound(
            0x1018,
            "Identity object",
            ObjectKind::Record,
            Const,
            vec![
                ("Vendor-ID", U32, Const, VENDOR_ID.into(), false),
                ("Product code", U32, Const, product.into(), false),
                ("Revision number", U32, Const, REVISION.into(), false),
                ("Serial number", U32, Const, serial, false),
            ],
        );
    }
}

/// A PDO mapping entry: index << 16 | sub-index << 8 | length in bits.
pub fn mapping_value(a: Address, t: DataType) -> i64 {
    (i64::from(a.index) << 16) | (i64::from(a.sub) << 8) | (8 * t.size() as i64)
}

impl Dictionary {
    fn from_builder(mut b: Builder) -> Self {
        b.objects.sort_by_key(|o| o.index);
        let values = b
            .objects
            .iter()
            .flat_map(|o| o.entries.iter().map(|e| (e.addr, e.default)))
            .collect();
        let texts = b
            .objects
            .iter()
            .flat_map(|o| o.entries.iter())
            .filter_map(|e| Some((e.addr, e.text?.as_bytes().to_vec())))
            .collect();
        Self {
            node_id: b.node_id,
            objects: b.objects,
            values,
            texts,
        }
    }

    /// The drive's dictionary (CiA 301 communication objects with the consumer heartbeat
    /// 0x1016:01; RPDO1, TPDO1 and TPDO2 with dynamic mapping, by default the layout of
    /// `sea_canopen::pdo`, and RPDO1's event timer 0x1400:05 as its deadline; CiA 402
    /// objects of cyclic synchronous velocity, abort connection option code 0x6007 and
    /// quick stop option code 0x605A; the manufacturer object 0x2000:00 "RPDO timeout"
    /// of [`crate::watchdog`]).
    pub fn drive(rig: &Rig) -> Self {
        use Access::*;
        use DataType::*;
        let mut b = Builder {
            node_id: rig.drive_id,
            objects: Vec::new(),
        };
        b.communication(DRIVE_DEVICE_TYPE, DRIVE_PRODUCT, DRIVE_NAME);
        b.var(ERROR_CODE, "Error code", U16, Ro, false, 0);
        b.text(TEST_STRING, "SDO test string", Rw, "");
        b.compound(
            0x1016,
            "Consumer heartbeat time",
            ObjectKind::Array,
            Const,
            vec![("Consumer heartbeat time 1", U32, Rw, 0, false)],
        );
        b.pdo(
            PdoDirection::Rpdo,
            1,
            cob::rpdo1(0),
            &[(od::CONTROLWORD, U16), (od::TARGET_VELOCITY, I32)],
            ("RPDO1 communication parameter", "RPDO1 mapping parameter"),
        );
        b.pdo(
            PdoDirection::Tpdo,
            1,
            cob::tpdo1(0),
            &[(od::STATUSWORD, U16), (od::POSITION_ACTUAL, I32)],
            ("TPDO1 communication parameter", "TPDO1 mapping parameter"),
        );
        b.pdo(
            PdoDirection::Tpdo,
            2,
            cob::tpdo2(0),
            &[(od::VELOCITY_ACTUAL, I32)],
            ("TPDO2 communication parameter", "TPDO2 mapping parameter"),
        );
        b.var(
            od::ABORT_CONNECTION_OPTION,
            "Abort connection option code",
            I16,
            Rw,
            false,
            DEFAULT_ABORT_CONNECTION_OPTION,
        );
        b.var(
            od::QUICK_STOP_OPTION,
            "Quick stop option code",
            I16,
            Rw,
            false,
            DEFAULT_QUICK_STOP_OPTION,
        );
        b.var(od::CONTROLWORD, "Controlword", U16, Rw, true, 0);
        b.var(od::STATUSWORD, "Statusword", U16, Ro, true, 0);
        b.var(
            od::MODES_OF_OPERATION,
            "Modes of operation",
            I8,
            Rw,
            false,
            0,
        );
        b.var(
            od::MODES_OF_OPERATION_DISPLAY,
            "Modes of operation display",
            I8,
            Ro,
            false,
            0,
        );
        b.var(
            od::POSITION_ACTUAL,
            "Position actual value",
            I32,
            Ro,
            true,
            0,
        );
        b.var(
            od::VELOCITY_ACTUAL,
            "Velocity actual value",
            I32,
            Ro,
            true,
            0,
        );
        b.var(
            od::QUICK_STOP_DECELERATION,
            "Quick stop deceleration",
            U32,
            Rw,
            false,
            rig.quick_stop.deceleration_rpm_s.into(),
        );
        b.var(od::TARGET_VELOCITY, "Target velocity", I32, Rw, true, 0);
        b.var(
            od::RPDO_TIMEOUT_MS,
            "RPDO timeout",
            U16,
            Rw,
            false,
            DEFAULT_RPDO_TIMEOUT_MS.into(),
        );
        Self::from_builder(b)
    }

    /// The handle encoder's dictionary (CiA 301 communication objects, CiA 406 position
    /// value, its TPDO1 with dynamic mapping).
    pub fn encoder(rig: &Rig) -> Self {
        let mut b = Builder {
            node_id: rig.encoder_id,
            objects: Vec::new(),
        };
        b.communication(ENCODER_DEVICE_TYPE, ENCODER_PRODUCT, ENCODER_NAME);
        b.pdo(
            PdoDirection::Tpdo,
            1,
            cob::tpdo1(0),
            &[(od::ENCODER_POSITION, DataType::I32)],
            ("TPDO1 communication parameter", "TPDO1 mapping parameter"),
        );
        b.var(
            od::ENCODER_POSITION,
            "Position value",
            DataType::I32,
            Access::Ro,
            true,
            0,
        );
        Self::from_builder(b)
    }

    /// The node id the node-relative defaults were computed for.
    pub fn node_id(&self) -> u8 {
        self.node_id
    }

    /// The objects, in index order.
    pub fn objects(&self) -> &[Object] {
        &self.objects
    }

    /// Every entry.
    pub fn entries(&self) -> impl Iterator<Item = &Entry> {
        self.objects.iter().flat_map(|o| o.entries.iter())
    }

    fn entry(&self, a: Address) -> Result<&Entry, AbortCode> {
        let obj = self
            .objects
            .iter()
            .find(|o| o.index == a.index)
            .ok_or(AbortCode::NO_OBJECT)?;
        obj.entries
            .iter()
            .find(|e| e.addr.sub == a.sub)
            .ok_or(AbortCode::NO_SUBINDEX)
    }

    /// The current value (the device's own view: no access check).
    pub fn get(&self, a: Address) -> Option<i64> {
        self.values.get(&a).copied()
    }

    /// Sets a value from the device side (live values; no access check). Unknown
    /// addresses are ignored: the device only updates its own entries.
    pub fn set(&mut self, a: Address, v: i64) {
        if let Some(slot) = self.values.get_mut(&a) {
            *slot = v;
        }
    }

    /// An SDO upload of a number: the value, encoded with its type's width (a string
    /// of 1 to 4 bytes as its bytes; a longer or empty one 0x06070012, it needs
    /// [`Dictionary::read_bytes`]).
    pub fn read(&self, a: Address) -> Result<Value, AbortCode> {
        let e = self.entry(a)?;
        if e.data_type == DataType::VisibleString {
            return Value::from_bytes(&self.texts[&a]).ok_or(AbortCode::LENGTH_TOO_HIGH);
        }
        if a.index == ERROR_HISTORY && a.sub > 0 && i64::from(a.sub) > self.values[&at(a.index, 0)]
        {
            // CiA 301: only the errors recorded can be read.
            return Err(AbortCode::NO_DATA);
        }
        Ok(e.data_type.encode(self.values[&a]))
    }

    /// An SDO upload of any entry: its bytes (a string's, of any length).
    pub fn read_bytes(&self, a: Address) -> Result<Vec<u8>, AbortCode> {
        match self.entry(a)?.data_type {
            DataType::VisibleString => Ok(self.texts[&a].clone()),
            _ => self.read(a).map(|v| v.bytes().to_vec()),
        }
    }

    /// Whether `a` is a VISIBLE_STRING entry (`Err` when there is no such entry).
    pub fn is_text(&self, a: Address) -> Result<bool, AbortCode> {
        Ok(self.entry(a)?.data_type == DataType::VisibleString)
    }

    /// Checks that `a` exists and is writable (the initiate of a segmented download).
    pub fn check_writable(&self, a: Address) -> Result<(), AbortCode> {
        match self.entry(a)?.access {
            Access::Rw => Ok(()),
            _ => Err(AbortCode::READ_ONLY),
        }
    }

    /// An SDO download of a VISIBLE_STRING entry: stored when writable and at most
    /// [`MAX_TEXT`] bytes.
    pub fn write_text(&mut self, a: Address, bytes: &[u8]) -> Result<(), AbortCode> {
        self.check_writable(a)?;
        if !self.is_text(a)? {
            return Err(AbortCode::LENGTH_MISMATCH);
        }
        if bytes.len() > MAX_TEXT {
            return Err(AbortCode::LENGTH_TOO_HIGH);
        }
        self.texts.insert(a, bytes.to_vec());
        Ok(())
    }

    /// The current text of a VISIBLE_STRING entry.
    pub fn text(&self, a: Address) -> Option<&[u8]> {
        self.texts.get(&a).map(Vec::as_slice)
    }

    /// Records an error in the pre-defined error field 0x1003 (CiA 301: the newest at
    /// sub-index 1, the others one down, the oldest dropped beyond
    /// [`ERROR_HISTORY_ENTRIES`]) and, on a drive, in its error code 0x603F (CiA 402).
    /// Code 0 (error reset) records nothing in the history and clears 0x603F.
    pub fn record_error(&mut self, code: u16) {
        self.set(ERROR_CODE, code.into());
        if code == 0 {
            return;
        }
        for sub in (2..=ERROR_HISTORY_ENTRIES).rev() {
            let older = self.get(at(ERROR_HISTORY, sub - 1)).unwrap_or(0);
            self.set(at(ERROR_HISTORY, sub), older);
        }
        self.set(at(ERROR_HISTORY, 1), code.into());
        let n = self.get(at(ERROR_HISTORY, 0)).unwrap_or(0);
        self.set(
            at(ERROR_HISTORY, 0),
            (n + 1).min(i64::from(ERROR_HISTORY_ENTRIES)),
        );
    }

    /// Checks an SDO download and decodes its value: the entry exists, is writable and
    /// the data has its type's size (`size_indicated = false`: the client left the size
    /// open, and the low bytes are taken). Nothing is stored: see [`Dictionary::store`].
    pub fn check_write(
        &self,
        a: Address,
        v: &Value,
        size_indicated: bool,
    ) -> Result<i64, AbortCode> {
        let e = self.entry(a)?;
        if e.access != Access::Rw {
            return Err(AbortCode::READ_ONLY);
        }
        let n = e.data_type.size();
        if v.bytes().len() < n || (size_indicated && v.bytes().len() != n) {
            return Err(AbortCode::LENGTH_MISMATCH);
        }
        Ok(e.data_type.decode(v.bytes()))
    }

    /// The CiA 301 / CiA 402 rules a write that passed [`Dictionary::check_write`] must
    /// also meet, as a standard device applies them:
    ///
    /// - PDO COB-ID (0x14xx:01, 0x18xx:01): while the PDO is valid (bit 31 clear) its
    ///   CAN-ID cannot change; 29-bit identifiers and CAN-IDs above 0x7FF are refused
    ///   (0x06090030 value range).
    /// - Transmission type (0x14xx:02, 0x18xx:02): this device does only 1, synchronous
    ///   every SYNC (others 0x06090030).
    /// - Mapping (CiA 301 7.4.8.10 / .11, the sequence "disable the PDO, count 0, entries,
    ///   count, enable"): the count and the entries only while the PDO is not valid, the
    ///   entries only while the count is 0 (both 0x08000022 device state); an entry must
    ///   name an existing, mappable object of its length, readable for a TPDO and
    ///   writable for an RPDO (0x06020000 / 0x06090011, else 0x06040041); a count above
    ///   [`MAPPING_ENTRIES`] is 0x06090030, one whose entries are not all valid 0x06040041,
    ///   one whose objects exceed 64 bits 0x06040042.
    /// - 0x1003:00 (number of errors): only 0, which clears the history (CiA 301).
    /// - 0x6007 abort connection option: 0..=3 (the negative, manufacturer-specific values
    ///   are none of this device's: 0x06090030); 0x605A quick stop option: 0..=8.
    pub fn check_rules(&self, a: Address, v: i64) -> Result<(), AbortCode> {
        if a == at(ERROR_HISTORY, 0) {
            // CiA 301: only 0 may be written, and it clears the history.
            return if v == 0 {
                Ok(())
            } else {
                Err(AbortCode::INVALID_VALUE)
            };
        }
        if a == od::ABORT_CONNECTION_OPTION {
            return if (0..=3).contains(&v) {
                Ok(())
            } else {
                Err(AbortCode::INVALID_VALUE)
            };
        }
        if a == od::QUICK_STOP_OPTION {
            return if (0..=8).contains(&v) {
                Ok(())
            } else {
                Err(AbortCode::INVALID_VALUE)
            };
        }
        let Some((dir, is_mapping)) = pdo_record(a.index) else {
            return Ok(());
        };
        let comm = if is_mapping { a.index - 0x200 } else { a.index };
        let cob = self.get(at(comm, od::PDO_COB_ID)).unwrap_or(0) as u32;
        let valid = cob & od::PDO_COB_ID_INVALID == 0;
        if !is_mapping {
            return match a.sub {
                od::PDO_COB_ID => {
                    let new = v as u32;
                    // Bit 29 (and bits 11..28): a 29-bit CAN-ID, which this device does
                    // not do; a valid PDO's CAN-ID cannot change.
                    let extended = new & 0x3FFF_F800 != 0;
                    let moved =
                        valid && new & od::PDO_COB_ID_INVALID == 0 && new & 0x7FF != cob & 0x7FF;
                    if extended || moved {
                        Err(AbortCode::INVALID_VALUE)
                    } else {
                        Ok(())
                    }
                }
                od::PDO_TRANSMISSION_TYPE if v != TRANSMISSION_SYNC => {
                    Err(AbortCode::INVALID_VALUE)
                }
                _ => Ok(()),
            };
        }
        if valid {
            return Err(AbortCode::DEVICE_STATE);
        }
        if a.sub == 0 {
            if v > i64::from(MAPPING_ENTRIES) {
                return Err(AbortCode::INVALID_VALUE);
            }
            let mut bits = 0u32;
            for sub in 1..=v as u8 {
                let e = self.get(at(a.index, sub)).unwrap_or(0) as u32;
                self.check_mapped(dir, e)
                    .map_err(|_| AbortCode::CANNOT_MAP)?;
                bits += e & 0xFF;
            }
            return if bits > 64 {
                Err(AbortCode::MAPPING_TOO_LONG)
            } else {
                Ok(())
            };
        }
        if self.get(at(a.index, 0)).unwrap_or(0) != 0 {
            return Err(AbortCode::DEVICE_STATE);
        }
        if v == 0 {
            // Clearing an entry is always allowed.
            return Ok(());
        }
        self.check_mapped(dir, v as u32)
    }

    /// Whether mapping entry `e` names an object a PDO of `dir` can carry.
    fn check_mapped(&self, dir: PdoDirection, e: u32) -> Result<(), AbortCode> {
        let m = Mapped::from_value(e);
        let entry = self.entry(m.addr)?;
        let usable = match dir {
            PdoDirection::Rpdo => entry.access == Access::Rw,
            PdoDirection::Tpdo => true,
        };
        if entry.pdo_mappable && usable && usize::from(m.bits) == 8 * entry.data_type.size() {
            Ok(())
        } else {
            Err(AbortCode::CANNOT_MAP)
        }
    }

    /// The COB-ID of the PDO whose communication record is `comm`, `None` while the PDO
    /// is not valid (bit 31 of sub-index 1).
    pub fn pdo_cob_id(&self, comm: u16) -> Option<u16> {
        let v = self.get(at(comm, od::PDO_COB_ID))? as u32;
        (v & od::PDO_COB_ID_INVALID == 0).then_some((v & 0x7FF) as u16)
    }

    /// The objects mapped by mapping record `map` (its count of entries).
    pub fn pdo_mapping(&self, map: u16) -> impl Iterator<Item = Mapped> + '_ {
        let n = self.get(at(map, 0)).unwrap_or(0) as u8;
        (1..=n).map(move |sub| Mapped::from_value(self.get(at(map, sub)).unwrap_or(0) as u32))
    }

    /// A TPDO's payload: the objects of mapping record `map`, little-endian, each
    /// through `value` (the device's current value by default: an injected glitch
    /// changes one). Returns the bytes and their number.
    pub fn tpdo_payload(
        &self,
        map: u16,
        mut value: impl FnMut(Address, i64) -> i64,
    ) -> ([u8; 8], usize) {
        let mut out = [0u8; 8];
        let mut len = 0;
        for m in self.pdo_mapping(map) {
            let n = usize::from(m.bits / 8);
            if len + n > out.len() {
                break; // refused at mapping time; never reached
            }
            let v = value(m.addr, self.get(m.addr).unwrap_or(0));
            out[len..len + n].copy_from_slice(&v.to_le_bytes()[..n]);
            len += n;
        }
        (out, len)
    }

    /// An RPDO's payload taken apart by mapping record `map`: each mapped object with
    /// its value (sign-extended by its type); `None` when the length is not the
    /// mapping's (CiA 301: such a PDO is not processed).
    pub fn rpdo_values(&self, map: u16, data: &[u8]) -> Option<Vec<(Address, i64)>> {
        let mut at_byte = 0;
        let mut out = Vec::with_capacity(2);
        for m in self.pdo_mapping(map) {
            let n = usize::from(m.bits / 8);
            let b = data.get(at_byte..at_byte + n)?;
            let t = self.entry(m.addr).ok()?.data_type;
            out.push((m.addr, t.decode(b)));
            at_byte += n;
        }
        (at_byte == data.len()).then_some(out)
    }

    /// Stores a value checked by [`Dictionary::check_write`] (0 in 0x1003:00 clears
    /// the error history).
    pub fn store(&mut self, a: Address, v: i64) {
        self.set(a, v);
        if a == at(ERROR_HISTORY, 0) {
            for sub in 1..=ERROR_HISTORY_ENTRIES {
                self.set(at(ERROR_HISTORY, sub), 0);
            }
        }
    }

    /// Restores the defaults of the entries with index in `range` (0x1000..=0x1FFF for
    /// a communication reset, everything for a node reset).
    pub fn reset(&mut self, range: std::ops::RangeInclusive<u16>) {
        for o in &self.objects {
            if range.contains(&o.index) {
                for e in &o.entries {
                    self.values.insert(e.addr, e.default);
                    if let Some(t) = e.text {
                        self.texts.insert(e.addr, t.as_bytes().to_vec());
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_writes_and_refuses_like_an_sdo_server() {
        let rig = Rig::default();
        let mut d = Dictionary::drive(&rig);
        assert_eq!(d.read(od::VENDOR_ID), Ok(Value::u32(VENDOR_ID)));
        assert_eq!(
            d.read(at(0x1800, 1)),
            Ok(Value::u32(0x181)),
            "TPDO1 COB-ID of node 1"
        );
        assert_eq!(
            d.read(at(0x1A00, 2)),
            Ok(Value::u32(0x6064_0020)),
            "position actual, 32 bits"
        );
        assert_eq!(d.read(at(0x2100, 0)), Err(AbortCode::NO_OBJECT));
        assert_eq!(d.read(at(0x1018, 9)), Err(AbortCode::NO_SUBINDEX));
        assert_eq!(
            d.check_write(od::STATUSWORD, &Value::u16(1), true),
            Err(AbortCode::READ_ONLY)
        );
        assert_eq!(
            d.check_write(od::PRODUCER_HEARTBEAT_MS, &Value::u32(100), true),
            Err(AbortCode::LENGTH_MISMATCH)
        );
        // A client that leaves the size open sends 4 bytes; the low ones count.
        let v = d
            .check_write(od::PRODUCER_HEARTBEAT_MS, &Value::u32(100), false)
            .unwrap();
        d.store(od::PRODUCER_HEARTBEAT_MS, v);
        assert_eq!(d.read(od::PRODUCER_HEARTBEAT_MS), Ok(Value::u16(100)));
        let v = d
            .check_write(od::MODES_OF_OPERATION, &Value::i8(-3), true)
            .unwrap();
        assert_eq!(v, -3);
        d.reset(0x1000..=0x1FFF);
        assert_eq!(d.get(od::PRODUCER_HEARTBEAT_MS), Some(0));
    }

    #[test]
    fn the_encoder_maps_its_position_on_its_own_cob_id() {
        let d = Dictionary::encoder(&Rig::default());
        assert_eq!(d.read(at(0x1800, 1)), Ok(Value::u32(0x182)));
        assert_eq!(d.read(at(0x1A00, 0)), Ok(Value::u8(1)));
        assert_eq!(d.read(at(0x1A00, 1)), Ok(Value::u32(0x6004_0020)));
        assert_eq!(d.read(od::CONTROLWORD), Err(AbortCode::NO_OBJECT));
    }

    /// Writes as the SDO server does: the entry checks, then the CiA 301 rules.
    fn write(d: &mut Dictionary, a: Address, v: i64) -> Result<(), AbortCode> {
        let t = d.entry(a)?.data_type;
        let v = d.check_write(a, &t.encode(v), true)?;
        d.check_rules(a, v)?;
        d.store(a, v);
        Ok(())
    }

    #[test]
    fn pdo_mapping_follows_the_cia_301_sequence_and_its_abort_codes() {
        let mut d = Dictionary::drive(&Rig::default());
        let (count, e1, e2) = (at(0x1A01, 0), at(0x1A01, 1), at(0x1A01, 2));
        let comm = at(0x1801, 1);
        // While the PDO is valid its mapping cannot change, nor its CAN-ID.
        assert_eq!(write(&mut d, count, 0), Err(AbortCode::DEVICE_STATE));
        assert_eq!(write(&mut d, e1, 0x6041_0010), Err(AbortCode::DEVICE_STATE));
        assert_eq!(write(&mut d, comm, 0x291), Err(AbortCode::INVALID_VALUE));
        assert_eq!(write(&mut d, comm, 0x281), Ok(()), "the same CAN-ID");
        assert_eq!(write(&mut d, comm, 0x4000_0281), Ok(()), "bit 30: no RTR");
        assert_eq!(
            write(&mut d, comm, 0x2000_0281),
            Err(AbortCode::INVALID_VALUE),
            "29-bit"
        );
        // 1. disable; entries only with the count at 0.
        write(&mut d, comm, 0x8000_0281).unwrap();
        assert_eq!(
            write(&mut d, e1, 0x6041_0010),
            Err(AbortCode::DEVICE_STATE),
            "count is 1"
        );
        // 2. count 0; 3. entries, each checked.
        write(&mut d, count, 0).unwrap();
        assert_eq!(write(&mut d, e1, 0x2100_0010), Err(AbortCode::NO_OBJECT));
        assert_eq!(write(&mut d, e1, 0x6041_0710), Err(AbortCode::NO_SUBINDEX));
        assert_eq!(
            write(&mut d, e1, 0x6060_0008),
            Err(AbortCode::CANNOT_MAP),
            "not mappable"
        );
        assert_eq!(
            write(&mut d, e1, 0x6041_0020),
            Err(AbortCode::CANNOT_MAP),
            "16 bits, not 32"
        );
        write(&mut d, e1, 0x6041_0010).unwrap();
        write(&mut d, e2, 0x6064_0020).unwrap();
        for s in 3..=MAPPING_ENTRIES {
            write(&mut d, at(0x1A01, s), 0x6064_0020).unwrap();
        }
        // 4. the count: within the record, within 64 bits.
        assert_eq!(write(&mut d, count, 9), Err(AbortCode::INVALID_VALUE));
        assert_eq!(
            write(&mut d, count, 3),
            Err(AbortCode::MAPPING_TOO_LONG),
            "80 bits"
        );
        write(&mut d, count, 2).unwrap();
        // Transmission type: only 1 (synchronous).
        assert_eq!(
            write(&mut d, at(0x1801, 2), 254),
            Err(AbortCode::INVALID_VALUE)
        );
        write(&mut d, at(0x1801, 2), 1).unwrap();
        // 5. enable, on a new CAN-ID (allowed together with the valid bit).
        write(&mut d, comm, 0x291).unwrap();
        assert_eq!(d.pdo_cob_id(0x1801), Some(0x291));
        let (data, len) = d.tpdo_payload(0x1A01, |_, v| v);
        assert_eq!(len, 6);
        assert_eq!(&data[..6], &[0, 0, 0, 0, 0, 0]);
        // A count whose entries are not all valid is refused.
        write(&mut d, comm, 0x8000_0291).unwrap();
        write(&mut d, count, 0).unwrap();
        write(&mut d, e1, 0).unwrap();
        assert_eq!(write(&mut d, count, 1), Err(AbortCode::CANNOT_MAP));
        assert_eq!(d.pdo_cob_id(0x1801), None, "disabled");
        // An RPDO maps only writable objects.
        write(&mut d, at(0x1400, 1), 0x8000_0201).unwrap();
        write(&mut d, at(0x1600, 0), 0).unwrap();
        assert_eq!(
            write(&mut d, at(0x1600, 1), 0x6041_0010),
            Err(AbortCode::CANNOT_MAP)
        );
        write(&mut d, at(0x1600, 1), 0x60FF_0020).unwrap();
        write(&mut d, at(0x1600, 2), 0x6040_0010).unwrap();
        write(&mut d, at(0x1600, 0), 2).unwrap();
        let v = d
            .rpdo_values(0x1600, &[0xFF, 0xFF, 0xFF, 0xFF, 0x0F, 0x00])
            .unwrap();
        assert_eq!(v, vec![(od::TARGET_VELOCITY, -1), (od::CONTROLWORD, 0x0F)]);
        assert_eq!(
            d.rpdo_values(0x1600, &[0; 4]),
            None,
            "a short RPDO is not processed"
        );
        // The option codes take the values this drive knows.
        assert_eq!(
            write(&mut d, od::ABORT_CONNECTION_OPTION, -1),
            Err(AbortCode::INVALID_VALUE)
        );
        write(&mut d, od::ABORT_CONNECTION_OPTION, 3).unwrap();
        assert_eq!(
            write(&mut d, od::QUICK_STOP_OPTION, 9),
            Err(AbortCode::INVALID_VALUE)
        );
        write(&mut d, od::QUICK_STOP_OPTION, 2).unwrap();
        // A communication reset restores the predefined connection set.
        d.reset(0x1000..=0x1FFF);
        assert_eq!(d.pdo_cob_id(0x1400), Some(0x201));
        assert_eq!(
            d.pdo_mapping(0x1600).collect::<Vec<_>>(),
            sea_canopen::pdo::DRIVE_RPDO1_MAPPING
        );
    }
}
