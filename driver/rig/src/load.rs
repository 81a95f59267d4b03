//! Reading a rig file: its tables as written, each value checked on its own as its table
//! is applied (one function per table), then the values against each other
//! ([`crate::cross`]). Every problem is collected and reported at once, each at the line
//! of its key; only a file that is not TOML of the rig file's shape (an unknown key, a
//! value of the wrong type) stops at the first, as the TOML parser does.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use sea_canopen::od::{self, Address};
use sea_canopen::pdo::{self, Mapped};
use serde::Deserialize;

use sea_synth::plant::SeaPlant;
use sea_synth::toml_file::{self, FileError};

use crate::bounds::*;
use crate::{ExpectedIdentity, LossObject, QuickStop, Rig, VendorSdo, check_rate};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RigFile {
    plant: Option<PathBuf>,
    rate_hz: Option<f64>,
    min_env_damping: Option<f64>,
    drive: Option<DriveTable>,
    encoder: Option<EncoderTable>,
    bus: Option<BusTable>,
    limits: Option<LimitsTable>,
    quick_stop: Option<QuickStopTable>,
    sim: Option<SimTable>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SimTable {
    backlash_rad: Option<f64>,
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
    required: Option<Vec<String>>,
    pdo: Option<DrivePdoTable>,
    sdo: Option<Vec<SdoTable>>,
    identity: Option<IdentityTable>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct IdentityTable {
    device_type: Option<u32>,
    vendor: Option<u32>,
    product: Option<u32>,
    revision: Option<u32>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DrivePdoTable {
    tpdo1: Option<Vec<u32>>,
    tpdo2: Option<Vec<u32>>,
    rpdo1: Option<Vec<u32>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EncoderPdoTable {
    tpdo1: Option<Vec<u32>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SdoTable {
    index: u16,
    subindex: u8,
    size: u8,
    value: i64,
    #[serde(default)]
    deadline_ms: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EncoderTable {
    node_id: Option<u8>,
    heartbeat_ms: Option<u16>,
    resolution_um: Option<f64>,
    noise_um: Option<f64>,
    pdo: Option<EncoderPdoTable>,
    identity: Option<IdentityTable>,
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

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct QuickStopTable {
    deceleration_rpm_s: Option<u32>,
    standstill_rpm: Option<u32>,
    standstill_ms: Option<u32>,
    timeout_margin_ms: Option<u32>,
}

/// The problems found in one rig file, each at the line of its key, and which keys were
/// refused (a rule between values skips a value that was refused on its own: the rig
/// keeps the default there, and a second error about the default would mislead).
pub(crate) struct Problems<'a> {
    path: &'a Path,
    /// The file's text; `None` for a rig checked as it is, without a file
    /// ([`rules_of`]).
    text: Option<&'a str>,
    found: Vec<FileError>,
    refused: HashSet<(String, String)>,
}

impl<'a> Problems<'a> {
    fn new(path: &'a Path, text: Option<&'a str>) -> Self {
        Self {
            path,
            text,
            found: Vec::new(),
            refused: HashSet::new(),
        }
    }

    /// A problem with `[table] key` (`table` `""`: the top level), at its line.
    pub(crate) fn at(&mut self, table: &str, key: &str, message: String) {
        self.at_entry(table, 0, key, message);
    }

    /// A problem with `key` of the `entry`th (0-based) `[[table]]`.
    pub(crate) fn at_entry(&mut self, table: &str, entry: usize, key: &str, message: String) {
        self.refused.insert((table.to_string(), key.to_string()));
        let e = match self.text {
            Some(text) if !table.is_empty() => {
                FileError::at_entry_key(self.path, text, table, entry, key, message)
            }
            text => FileError::at_line(
                self.path,
                text.and_then(|t| toml_file::key_line(t, "", key)),
                message,
            ),
        };
        self.found.push(e);
    }

    /// A problem between values: at the line of the first of `keys` (`(table, key)`)
    /// the file writes; the line is unknown when every one is left at its default.
    pub(crate) fn between(&mut self, keys: &[(&str, &str)], message: String) {
        let line = keys
            .iter()
            .find_map(|(t, k)| toml_file::key_line(self.text?, t, k));
        self.found
            .push(FileError::at_line(self.path, line, message));
    }

    /// True when none of `keys` was refused on its own (`("", "plant")`: the plant
    /// file, for a rule that uses the plant).
    pub(crate) fn usable(&self, keys: &[(&str, &str)]) -> bool {
        keys.iter()
            .all(|(t, k)| !self.refused.contains(&(t.to_string(), k.to_string())))
    }

    /// The value of `[table] key` as a message shows it: `` `[table] key` = VALUE``,
    /// with `(the default)` when the file does not write the key.
    pub(crate) fn shown(&self, table: &str, key: &str, value: impl std::fmt::Display) -> String {
        let written = self
            .text
            .is_none_or(|text| toml_file::key_line(text, table, key).is_some());
        let default = if !written { " (the default)" } else { "" };
        format!("{} = {value}{default}", name(table, key))
    }

    /// `Ok` when no problem was found, else all of them as one error.
    fn finish(self) -> Result<(), FileError> {
        FileError::collect(self.path, self.found)
    }
}

/// `v` as a message shows it: in exponent notation when very large or very small
/// (`1e300`, not its 301 digits).
pub(crate) fn num(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-3..1e9).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        v.to_string()
    }
}

/// `` `key` `` at the top level, `` `[table] key` `` in a table.
pub(crate) fn name(table: &str, key: &str) -> String {
    if table.is_empty() {
        format!("`{key}`")
    } else {
        format!("`[{table}] {key}`")
    }
}

/// The rig of `text` (the rig file `path`): every table applied over the defaults, then
/// the rules between values; all problems at once.
pub(crate) fn rig_of_text(path: &Path, text: &str) -> Result<Rig, FileError> {
    let f: RigFile = toml_file::parse(path, text)?;
    let mut p = Problems::new(path, Some(text));
    let mut rig = Rig::default();
    top_level(path, &f, &mut rig, &mut p);
    if let Some(d) = f.drive {
        drive_table(d, &mut rig, &mut p);
    }
    if let Some(e) = f.encoder {
        encoder_table(e, &mut rig, &mut p);
    }
    if let Some(b) = f.bus {
        bus_table(b, &mut rig, &mut p);
    }
    if let Some(l) = f.limits {
        limits_table(l, &mut rig, &mut p);
    }
    if let Some(q) = f.quick_stop {
        quick_stop_table(q, &mut rig.quick_stop, &mut p);
    }
    if let Some(s) = f.sim {
        sim_table(s, &mut rig, &mut p);
    }
    crate::cross::cross_checks(&rig, &mut p);
    p.finish().map(|()| rig)
}

/// What the rules between values ([`crate::cross`], and the vendor deadlines against
/// the period) find in `rig` as it is, each problem's message: none for a rig as a rig
/// file loads it, unless a value was changed after (the rate by `--rate`).
pub(crate) fn rules_of(rig: &Rig) -> Vec<String> {
    let mut p = Problems::new(Path::new(""), None);
    for (i, v) in rig.drive_sdo.iter().enumerate() {
        vendor_deadline(i, v, rig, &mut p);
    }
    crate::cross::cross_checks(rig, &mut p);
    p.found.into_iter().map(|e| e.message).collect()
}

/// `plant`, `rate_hz` and `min_env_damping`.
fn top_level(path: &Path, f: &RigFile, rig: &mut Rig, p: &mut Problems) {
    if let Some(file) = &f.plant {
        let file = path.parent().unwrap_or(Path::new(".")).join(file);
        match SeaPlant::from_file(&file) {
            Ok(plant) => rig.plant = plant,
            Err(e) => {
                // The plant file's own error, naming that file and its line.
                p.refused.insert((String::new(), "plant".into()));
                p.found.push(e);
            }
        }
    }
    if let Some(r) = f.rate_hz {
        match check_rate(r) {
            Ok(r) => rig.rate_hz = r,
            Err(m) => p.at("", "rate_hz", format!("`rate_hz`: {m}")),
        }
    }
    if let Some(b) = f.min_env_damping {
        if b.is_finite() && (0.0..=MAX_ENV_DAMPING_N_S_PER_M).contains(&b) {
            rig.min_env_damping = b;
        } else {
            p.at(
                "",
                "min_env_damping",
                format!(
                    "`min_env_damping` must be 0..={MAX_ENV_DAMPING_N_S_PER_M} N s/m, got {}: it is the damping the hand may be relied on to add, and human arm damping at the hand is about 2-20 N s/m (default 1)",
                    num(b)
                ),
            );
        }
    }
}

/// A CANopen node id, 1..=127, of `[table] key`.
fn node_id(table: &str, key: &str, id: u8, p: &mut Problems) -> Option<u8> {
    if (1..=127).contains(&id) {
        Some(id)
    } else {
        p.at(
            table,
            key,
            format!(
                "{} must be a CANopen node id 1..=127, got {id}",
                name(table, key)
            ),
        );
        None
    }
}

/// A producer heartbeat time of `[table] key`, > 0 ms.
fn heartbeat(table: &str, key: &str, ms: u16, p: &mut Problems) -> Option<u16> {
    if ms > 0 {
        Some(ms)
    } else {
        p.at(
            table,
            key,
            format!(
                "{} must be > 0 ms: the driver supervises the nodes by their heartbeats",
                name(table, key)
            ),
        );
        None
    }
}

/// `[drive]` with its `[drive.pdo]` and `[[drive.sdo]]`.
fn drive_table(d: DriveTable, rig: &mut Rig, p: &mut Problems) {
    const T: &str = "drive";
    if let Some(id) = d.node_id.and_then(|id| node_id(T, "node_id", id, p)) {
        rig.drive_id = id;
    }
    if let Some(n) = d.increments_per_rev {
        if n.is_finite() && n.fract() == 0.0 && (1.0..=MAX_INCREMENTS_PER_REV).contains(&n) {
            rig.increments_per_rev = n;
        } else {
            p.at(
                T,
                "increments_per_rev",
                format!(
                    "`[drive] increments_per_rev` must be a whole number of encoder increments per motor turn, 1..={MAX_INCREMENTS_PER_REV} (2^24, a 24-bit encoder: the position 0x6064 is an i32 in increments), got {}",
                    num(n)
                ),
            );
        }
    }
    if let Some(s) = d.direction {
        if s == 1 || s == -1 {
            rig.direction = f64::from(s);
        } else {
            p.at(
                T,
                "direction",
                format!("`[drive] direction` must be 1 or -1, got {s}"),
            );
        }
    }
    if let Some(h) = d
        .heartbeat_ms
        .and_then(|h| heartbeat(T, "heartbeat_ms", h, p))
    {
        rig.drive_heartbeat_ms = h;
    }
    if let Some(t) = d.rpdo_timeout_ms {
        rig.drive_rpdo_timeout_ms = t;
    }
    if let Some(t) = d.heartbeat_consumer_ms {
        rig.drive_heartbeat_consumer_ms = t;
    }
    for n in d.required.unwrap_or_default() {
        match LossObject::ALL.into_iter().find(|o| o.key() == n) {
            Some(o) if !rig.required.contains(&o) => rig.required.push(o),
            Some(_) => {}
            None => {
                let names: Vec<_> = LossObject::ALL.iter().map(|o| o.key()).collect();
                p.at(
                    T,
                    "required",
                    format!(
                        "`[drive] required` names `{n}`, which is none of {}",
                        names.join(", ")
                    ),
                );
            }
        }
    }
    if let Some(pdo) = d.pdo {
        drive_pdo_table(pdo, rig, p);
    }
    if let Some(t) = d.identity {
        rig.identity.drive = identity_table("drive.identity", t, 402, p);
    }
    for (i, e) in d.sdo.unwrap_or_default().iter().enumerate() {
        if let Some(v) = vendor_sdo(i, e, &rig.drive_sdo, p) {
            vendor_deadline(i, &v, rig, p);
            rig.drive_sdo.push(v);
        }
    }
}

/// A `[[drive.sdo]]` deadline (`deadline_ms = true`, not 0) against the control period
/// (`rate_hz` is applied before the tables), as `[drive] rpdo_timeout_ms` is.
fn vendor_deadline(n: usize, v: &VendorSdo, rig: &Rig, p: &mut Problems) {
    if !v.deadline_ms || v.value == 0 || !p.usable(&[("", "rate_hz")]) {
        return;
    }
    let shown = format!(
        "`[[drive.sdo]]` entry {} ({:#06x}:{:02x}, `deadline_ms = true`) `value` = {} ms",
        n + 1,
        v.addr.index,
        v.addr.sub,
        v.value
    );
    if let Some(m) = crate::cross::node_deadline(rig, &shown, v.value) {
        p.at_entry("drive.sdo", n, "value", m);
    }
}

/// `[drive.pdo]`.
fn drive_pdo_table(t: DrivePdoTable, rig: &mut Rig, p: &mut Problems) {
    for (key, v, slot, want) in [
        (
            "tpdo1",
            t.tpdo1,
            &mut rig.pdo.drive_tpdo1,
            &pdo::DRIVE_TPDO1_MAPPING[..],
        ),
        (
            "tpdo2",
            t.tpdo2,
            &mut rig.pdo.drive_tpdo2,
            &pdo::DRIVE_TPDO2_MAPPING[..],
        ),
        (
            "rpdo1",
            t.rpdo1,
            &mut rig.pdo.drive_rpdo1,
            &pdo::DRIVE_RPDO1_MAPPING[..],
        ),
    ] {
        if let Some(v) = v {
            match layout("drive.pdo", key, &v, want) {
                Ok(m) => *slot = m,
                Err(m) => p.at("drive.pdo", key, m),
            }
        }
    }
}

/// `[encoder]` with its `[encoder.pdo]`.
fn encoder_table(e: EncoderTable, rig: &mut Rig, p: &mut Problems) {
    const T: &str = "encoder";
    if let Some(id) = e.node_id.and_then(|id| node_id(T, "node_id", id, p)) {
        rig.encoder_id = id;
    }
    if let Some(h) = e
        .heartbeat_ms
        .and_then(|h| heartbeat(T, "heartbeat_ms", h, p))
    {
        rig.encoder_heartbeat_ms = h;
    }
    if let Some(q) = e.resolution_um {
        if q.is_finite() && q >= 1.0 {
            rig.sensors.encoder_resolution_um = q;
        } else {
            p.at(
                T,
                "resolution_um",
                format!(
                    "`[encoder] resolution_um` must be >= 1 um (the position value 0x6004 counts whole micrometres), got {}",
                    num(q)
                ),
            );
        }
    }
    if let Some(n) = e.noise_um {
        match non_negative("`[encoder] noise_um`", "um", n) {
            Ok(n) => rig.sensors.encoder_noise_um = n,
            Err(m) => p.at(T, "noise_um", m),
        }
    }
    if let Some(t) = e.identity {
        rig.identity.encoder = identity_table("encoder.identity", t, 406, p);
    }
    if let Some(v) = e.pdo.and_then(|t| t.tpdo1) {
        match layout("encoder.pdo", "tpdo1", &v, &pdo::ENCODER_TPDO1_MAPPING) {
            Ok(m) => rig.pdo.encoder_tpdo1 = m,
            Err(m) => p.at("encoder.pdo", "tpdo1", m),
        }
    }
}

/// `[drive.identity]` or `[encoder.identity]` (`table`), whose node implements the
/// device profile `profile` (CiA 402, CiA 406): a `device_type` must name it in bits
/// 0-15 (CiA 301 0x1000).
fn identity_table(
    table: &str,
    t: IdentityTable,
    profile: u16,
    p: &mut Problems,
) -> ExpectedIdentity {
    let mut device_type = t.device_type;
    if let Some(d) = t.device_type
        && d & 0xFFFF != u32::from(profile)
    {
        device_type = None;
        p.at(
            table,
            "device_type",
            format!(
                "{} = {d:#010x} names device profile {} in bits 0-15, but this node is a CiA {profile} device ({profile:#06x}): write the value the device's manual or EDS gives for 0x1000 (such as {:#010x} for additional information {}), or leave the key out",
                name(table, "device_type"),
                d & 0xFFFF,
                (d & 0xFFFF_0000) | u32::from(profile),
                d >> 16,
            ),
        );
    }
    ExpectedIdentity {
        device_type,
        vendor: t.vendor,
        product: t.product,
        revision: t.revision,
    }
}

/// `[bus]`. The COB-ID of SYNC, the master's id and the deadlines are checked against
/// the other tables in [`crate::cross`], once every table is read.
fn bus_table(b: BusTable, rig: &mut Rig, p: &mut Problems) {
    const T: &str = "bus";
    if let Some(id) = b.sync_cob_id {
        if id == 0 || id > 0x7FF {
            p.at(
                T,
                "sync_cob_id",
                format!("`[bus] sync_cob_id` must be an 11-bit COB-ID 1..=0x7FF, got {id:#x}"),
            );
        } else {
            rig.sync_cob_id = id;
        }
    }
    if let Some(r) = b.bitrate {
        if (10_000..=1_000_000).contains(&r) {
            rig.bitrate = r;
        } else {
            p.at(
                T,
                "bitrate",
                format!("`[bus] bitrate` must be a classic CAN rate 10 kbit/s..1 Mbit/s, got {r}"),
            );
        }
    }
    if let Some(id) = b.master_id.and_then(|id| node_id(T, "master_id", id, p)) {
        rig.master_id = id;
    }
    if let Some(h) = b
        .master_heartbeat_ms
        .and_then(|h| heartbeat(T, "master_heartbeat_ms", h, p))
    {
        rig.master_heartbeat_ms = h;
    }
    if let Some(n) = b.heartbeat_timeout_periods {
        if n == 0 {
            p.at(
                T,
                "heartbeat_timeout_periods",
                "`[bus] heartbeat_timeout_periods` must be >= 1".into(),
            );
        } else {
            rig.heartbeat_timeout_periods = n;
        }
    }
    if let Some(ms) = b.missing_tpdo_ms {
        if ms == 0 {
            p.at(
                T,
                "missing_tpdo_ms",
                "`[bus] missing_tpdo_ms` must be >= 1 ms (at least one control period)".into(),
            );
        } else {
            rig.missing_tpdo_ms = ms;
        }
    }
}

/// `[limits]`: each a positive number within its physical range.
fn limits_table(l: LimitsTable, rig: &mut Rig, p: &mut Problems) {
    if let Some(v) = l
        .max_abs_tau_h_nm
        .and_then(|v| positive("max_abs_tau_h_nm", v, p))
    {
        rig.limits.max_abs_tau_h_nm = v;
    }
    if let Some(v) = l
        .handle_travel_m
        .and_then(|v| positive("handle_travel_m", v, p))
    {
        if v <= MAX_HANDLE_TRAVEL_M {
            rig.limits.handle_travel_m = v;
        } else {
            p.at(
                "limits",
                "handle_travel_m",
                format!(
                    "`[limits] handle_travel_m` = {} m either side of zero is beyond a handle's range: at most {MAX_HANDLE_TRAVEL_M} m (a span of 1 m is more than an arm holding a handle can follow)",
                    num(v)
                ),
            );
        }
    }
    if let Some(v) = l
        .max_handle_speed_m_s
        .and_then(|v| positive("max_handle_speed_m_s", v, p))
    {
        if v <= MAX_HANDLE_SPEED_M_S {
            rig.limits.max_handle_speed_m_s = v;
        } else {
            p.at(
                "limits",
                "max_handle_speed_m_s",
                format!(
                    "`[limits] max_handle_speed_m_s` = {} m/s is faster than a hand moves a handle: at most {MAX_HANDLE_SPEED_M_S} m/s (fast reaching peaks at 1-2 m/s; beyond, the encoder glitch check passes anything)",
                    num(v)
                ),
            );
        }
    }
}

/// `v`, the `[limits] key`, when it is a positive number.
fn positive(key: &str, v: f64, p: &mut Problems) -> Option<f64> {
    if v.is_finite() && v > 0.0 {
        Some(v)
    } else {
        p.at(
            "limits",
            key,
            format!("`[limits] {key}` must be a positive number, got {}", num(v)),
        );
        None
    }
}

/// `[quick_stop]`: the values on their own (the ramp and the standstill threshold are
/// checked against the plant's top speed in [`crate::cross`]).
fn quick_stop_table(t: QuickStopTable, q: &mut QuickStop, p: &mut Problems) {
    const T: &str = "quick_stop";
    if let Some(d) = t.deceleration_rpm_s {
        if d == 0 {
            p.at(
                T,
                "deceleration_rpm_s",
                "`[quick_stop] deceleration_rpm_s` must be > 0 rpm/s: a quick stop must ramp down"
                    .into(),
            );
        } else {
            q.deceleration_rpm_s = d;
        }
    }
    if let Some(v) = t.standstill_rpm {
        q.standstill_rpm = v;
    }
    for (key, v, slot) in [
        ("standstill_ms", t.standstill_ms, &mut q.standstill_ms),
        (
            "timeout_margin_ms",
            t.timeout_margin_ms,
            &mut q.timeout_margin_ms,
        ),
    ] {
        match v {
            Some(ms) if ms > MAX_QUICK_STOP_HOLD_MS => p.at(
                T,
                key,
                format!(
                    "`[quick_stop] {key}` = {ms} ms is beyond {MAX_QUICK_STOP_HOLD_MS} ms: the drive's velocity loop settles in about 0.1 s, so a second decides whether it stopped (the master then disables the power stage)"
                ),
            ),
            Some(ms) => *slot = ms,
            None => {}
        }
    }
}

/// `[sim]`.
fn sim_table(s: SimTable, rig: &mut Rig, p: &mut Problems) {
    if let Some(b) = s.backlash_rad {
        match non_negative("`[sim] backlash_rad`", "rad", b) {
            Ok(b) if b > MAX_BACKLASH_RAD => p.at(
                "sim",
                "backlash_rad",
                format!(
                    "`[sim] backlash_rad` = {b} rad is beyond {MAX_BACKLASH_RAD} rad (5.7 degrees of winch): no gear head has that much (the default is 0.001)"
                ),
            ),
            Ok(b) => rig.sensors.backlash_rad = b,
            Err(m) => p.at("sim", "backlash_rad", m),
        }
    }
}

/// A PDO layout key's mapping entries, which must be the layout `want` the codecs decode.
fn layout(table: &str, key: &str, v: &[u32], want: &[Mapped]) -> Result<Vec<Mapped>, String> {
    let got: Vec<Mapped> = v.iter().map(|&e| Mapped::from_value(e)).collect();
    if got == want {
        return Ok(got);
    }
    let list = |m: &[Mapped]| {
        m.iter()
            .map(|e| format!("{:#010x}", e.value()))
            .collect::<Vec<_>>()
            .join(", ")
    };
    Err(format!(
        "`[{table}] {key}` = [{}] is a layout the driver's PDO codecs cannot decode: it decodes only [{}] ({})",
        list(&got),
        list(want),
        want.iter()
            .map(Mapped::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    ))
}

/// The objects the driver writes at start-up from other keys (or by itself): a
/// `[[drive.sdo]]` entry may not write them too.
const DRIVER_OBJECTS: [(u16, &str); 8] = [
    (
        od::CONSUMER_HEARTBEAT_1.index,
        "the consumer heartbeat, from `[drive] heartbeat_consumer_ms`",
    ),
    (
        od::PRODUCER_HEARTBEAT_MS.index,
        "the producer heartbeat, from `[drive] heartbeat_ms`",
    ),
    (
        od::CONTROLWORD.index,
        "the controlword, in RPDO1 every cycle",
    ),
    (
        od::MODES_OF_OPERATION.index,
        "the mode of operation, 9 (cyclic synchronous velocity)",
    ),
    (
        od::ABORT_CONNECTION_OPTION.index,
        "the abort connection option, 3 (quick stop)",
    ),
    (
        od::QUICK_STOP_OPTION.index,
        "the quick stop option, 2 (ramp, then Switch on disabled)",
    ),
    (
        od::QUICK_STOP_DECELERATION.index,
        "the quick stop deceleration, from `[quick_stop] deceleration_rpm_s`",
    ),
    (
        od::TARGET_VELOCITY.index,
        "the target velocity, in RPDO1 every cycle",
    ),
];

/// Checks the `n`th (0-based) `[[drive.sdo]]` entry against itself and the entries
/// before it (`before`); `None` when refused (each problem is in `p`).
fn vendor_sdo(n: usize, e: &SdoTable, before: &[VendorSdo], p: &mut Problems) -> Option<VendorSdo> {
    const T: &str = "drive.sdo";
    let what = format!(
        "`[[drive.sdo]]` entry {} ({:#06x}:{:02x})",
        n + 1,
        e.index,
        e.subindex
    );
    let mut ok = true;
    let mut refuse = |key: &str, message: String| {
        p.at_entry(T, n, key, message);
        ok = false;
    };
    if !matches!(e.size, 1 | 2 | 4) {
        refuse(
            "size",
            format!(
                "{what}: `size` must be 1, 2 or 4 bytes (an expedited SDO), got {}",
                e.size
            ),
        );
    }
    if e.index < 0x1000 || (0x1400..=0x1BFF).contains(&e.index) {
        refuse(
            "index",
            format!(
                "{what}: `index` {:#06x} is not an object the rig file may write (below 0x1000: data types; 0x1400..0x1BFF: PDO parameters, set by the `pdo` keys)",
                e.index
            ),
        );
    }
    if let Some((_, why)) = DRIVER_OBJECTS.iter().find(|(i, _)| *i == e.index) {
        refuse(
            "index",
            format!(
                "{what}: `index` {:#06x} is {why}: the driver writes it, so an entry would fight the driver's value; remove the entry",
                e.index
            ),
        );
    }
    let addr = Address {
        index: e.index,
        sub: e.subindex,
    };
    if let Some(k) = before.iter().position(|b| b.addr == addr) {
        refuse(
            "index",
            format!(
                "{what} writes the object of entry {} again: one entry per object (the later would overwrite the earlier)",
                k + 1
            ),
        );
    }
    if e.deadline_ms && e.size == 1 {
        refuse(
            "deadline_ms",
            format!(
                "{what}: a `deadline_ms` entry needs `size` 2 or 4: lockstep runs write 5000 ms"
            ),
        );
    }
    let bits = 8 * u32::from(e.size.clamp(1, 4));
    let (min, max) = (-(1i64 << (bits - 1)), (1i64 << bits) - 1);
    if !(min..=max).contains(&e.value) {
        refuse(
            "value",
            format!(
                "{what}: `value` {} does not fit in {} bytes ({min}..={max})",
                e.value, e.size
            ),
        );
    }
    let mask = if bits == 32 {
        u32::MAX
    } else {
        (1u32 << bits) - 1
    };
    ok.then_some(VendorSdo {
        addr,
        size: e.size,
        value: (e.value as u32) & mask,
        deadline_ms: e.deadline_ms,
    })
}

/// Checks that `v` (`what`, in `unit`) is a finite number >= 0.
fn non_negative(what: &str, unit: &str, v: f64) -> Result<f64, String> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(format!(
            "{what} must be a number >= 0 {unit}, got {}",
            num(v)
        ))
    }
}

/// The COB-IDs the rig's nodes use (CiA 301 predefined connection set), with what each is.
pub(crate) fn node_cob_ids(drive: u8, encoder: u8, master: u8) -> Vec<(u16, String)> {
    use sea_canopen::cob;
    let mut v = vec![(cob::NMT, "NMT node control".to_string())];
    for (id, name) in [(drive, "drive"), (encoder, "encoder")] {
        v.extend([
            (cob::emcy(id), format!("{name}'s EMCY")),
            (cob::tpdo1(id), format!("{name}'s TPDO1")),
            (cob::tpdo2(id), format!("{name}'s TPDO2")),
            (cob::rpdo1(id), format!("{name}'s RPDO1")),
            (cob::sdo_tx(id), format!("{name}'s SDO response")),
            (cob::sdo_rx(id), format!("{name}'s SDO request")),
            (cob::heartbeat(id), format!("{name}'s heartbeat")),
        ]);
    }
    v.push((cob::heartbeat(master), "master's heartbeat".to_string()));
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The error of the rig file `rig.toml` holding `text`.
    fn refused(text: &str) -> String {
        Rig::from_text(Path::new("rig.toml"), text)
            .expect_err(text)
            .to_string()
    }

    #[test]
    fn increments_per_rev_is_a_whole_number_up_to_2_to_the_24() {
        for (v, shown) in [
            ("1e300", "1e300"),
            ("1.5", "1.5"),
            ("0", "0"),
            ("16777217", "16777217"),
        ] {
            let e = refused(&format!("[drive]\nincrements_per_rev = {v}\n"));
            assert_eq!(
                e,
                format!(
                    "rig.toml:2: `[drive] increments_per_rev` must be a whole number of encoder increments per motor turn, 1..=16777216 (2^24, a 24-bit encoder: the position 0x6064 is an i32 in increments), got {shown}"
                )
            );
        }
        let rig =
            Rig::from_text(Path::new("r"), "[drive]\nincrements_per_rev = 16777216\n").unwrap();
        assert_eq!(rig.increments_per_rev, MAX_INCREMENTS_PER_REV);
    }

    #[test]
    fn min_env_damping_is_within_a_human_hand_s_range() {
        for (v, shown) in [
            ("1e9", "1e9"),
            ("20.5", "20.5"),
            ("-1.0", "-1"),
            ("nan", "NaN"),
        ] {
            let e = refused(&format!("min_env_damping = {v}\n"));
            assert!(
                e.starts_with(&format!(
                    "rig.toml:1: `min_env_damping` must be 0..=20 N s/m, got {shown}: it is the damping the hand may be relied on to add"
                )),
                "{e}"
            );
        }
        let rig = Rig::from_text(Path::new("r"), "min_env_damping = 20.0\n").unwrap();
        assert_eq!(rig.min_env_damping, MAX_ENV_DAMPING_N_S_PER_M);
    }

    #[test]
    fn the_handle_s_travel_and_speed_are_a_hand_s() {
        let e = refused("[limits]\nhandle_travel_m = 1e9\n");
        assert!(
            e.starts_with("rig.toml:2: `[limits] handle_travel_m` = 1e9 m either side of zero is beyond a handle's range: at most 0.5 m"),
            "{e}"
        );
        let e = refused("[limits]\nmax_handle_speed_m_s = 6.0\n");
        assert!(
            e.starts_with("rig.toml:2: `[limits] max_handle_speed_m_s` = 6 m/s is faster than a hand moves a handle: at most 5 m/s"),
            "{e}"
        );
        let e = refused("[limits]\nmax_abs_tau_h_nm = 0.0\n");
        assert_eq!(
            e,
            "rig.toml:2: `[limits] max_abs_tau_h_nm` must be a positive number, got 0"
        );
        let l = Rig::from_text(
            Path::new("r"),
            "[limits]\nhandle_travel_m = 0.5\nmax_handle_speed_m_s = 5.0\n",
        )
        .unwrap()
        .limits;
        assert_eq!((l.handle_travel_m, l.max_handle_speed_m_s), (0.5, 5.0));
    }

    /// `timeout_margin_ms` is a `u32`: `4e9` (a float) is refused by its type, and
    /// 4,000,000,000 (which fits) by its bound; before, the quick stop waited 46 days.
    #[test]
    fn quick_stop_times_are_held_to_a_second() {
        let e = refused("[quick_stop]\ntimeout_margin_ms = 4e9\n");
        assert_eq!(
            e,
            "rig.toml:2: `timeout_margin_ms`: invalid type: floating point `4000000000.0`, expected u32"
        );
        for key in ["timeout_margin_ms", "standstill_ms"] {
            let e = refused(&format!("[quick_stop]\n{key} = 4000000000\n"));
            assert!(
                e.starts_with(&format!(
                    "rig.toml:2: `[quick_stop] {key}` = 4000000000 ms is beyond 1000 ms"
                )),
                "{e}"
            );
        }
        let q = Rig::from_text(
            Path::new("r"),
            "[quick_stop]\ntimeout_margin_ms = 1000\nstandstill_ms = 0\n",
        )
        .unwrap()
        .quick_stop;
        assert_eq!((q.timeout_margin_ms, q.standstill_ms), (1000, 0));
    }

    #[test]
    fn backlash_is_a_gear_head_s() {
        let e = refused("[sim]\nbacklash_rad = 0.5\n");
        assert!(
            e.starts_with("rig.toml:2: `[sim] backlash_rad` = 0.5 rad is beyond 0.1 rad"),
            "{e}"
        );
        let rig = Rig::from_text(Path::new("r"), "[sim]\nbacklash_rad = 0.1\n").unwrap();
        assert_eq!(rig.sensors.backlash_rad, MAX_BACKLASH_RAD);
    }

    #[test]
    fn a_vendor_entry_may_not_write_what_the_driver_writes_nor_an_object_twice() {
        let entry = |index: &str, value: u32| {
            format!("[[drive.sdo]]\nindex = {index}\nsubindex = 0\nsize = 2\nvalue = {value}\n")
        };
        let e = refused(&entry("0x6040", 15));
        assert_eq!(
            e,
            "rig.toml:2: `[[drive.sdo]]` entry 1 (0x6040:00): `index` 0x6040 is the controlword, in RPDO1 every cycle: the driver writes it, so an entry would fight the driver's value; remove the entry"
        );
        for i in [0x1016u16, 0x1017, 0x6007, 0x605A, 0x6060, 0x6085, 0x60FF] {
            let e = refused(&entry(&format!("{i:#06x}"), 1));
            assert!(e.contains("the driver writes it"), "{i:#06x}: {e}");
        }
        let e = refused(&format!("{}{}", entry("0x2000", 20), entry("0x2000", 30)));
        assert_eq!(
            e,
            "rig.toml:7: `[[drive.sdo]]` entry 2 (0x2000:00) writes the object of entry 1 again: one entry per object (the later would overwrite the earlier)"
        );
    }

    /// A vendor deadline is held to the bounds of the RPDO deadline, at its own line.
    #[test]
    fn a_vendor_deadline_is_checked_against_the_period() {
        let text = |v: u32| {
            format!(
                "rate_hz = 100.0\n[bus]\nmissing_tpdo_ms = 10\n[drive]\nrpdo_timeout_ms = 20\n[[drive.sdo]]\nindex = 0x2000\nsubindex = 0\nsize = 2\nvalue = {v}\ndeadline_ms = true\n"
            )
        };
        let e = refused(&text(15));
        assert_eq!(
            e,
            "rig.toml:10: `[[drive.sdo]]` entry 1 (0x2000:00, `deadline_ms = true`) `value` = 15 ms is shorter than 2 control periods (20 ms at `rate_hz` = 100 Hz): the loop sends once a period, so the deadline would trip at the least jitter; give at least 20 ms"
        );
        assert!(refused(&text(5000)).contains("`value` = 5000 ms is beyond 1000 ms"));
        assert_eq!(
            Rig::from_text(Path::new("r"), &text(20)).unwrap().drive_sdo[0].value,
            20
        );
        // 0 switches it off: a disabled watchdog, reported by the driver, not here.
        assert!(Rig::from_text(Path::new("r"), &text(0)).is_ok());
    }

    /// A device type of another profile is refused at its line, naming the table; the
    /// other identity keys are taken as written, in both tables.
    #[test]
    fn an_identity_s_device_type_must_name_the_node_s_profile() {
        let text = "[drive]\nnode_id = 3\n[drive.identity]\nvendor = 0x1234\ndevice_type = 0x00020196\n[encoder.identity]\ndevice_type = 0x00080192\nproduct = 7\n";
        let e = refused(text);
        assert!(
            e.starts_with("rig.toml:5: `[drive.identity] device_type` = 0x00020196 names device profile 406 in bits 0-15, but this node is a CiA 402 device (0x0192): write the value the device's manual or EDS gives for 0x1000 (such as 0x00020192 for additional information 2)"),
            "{e}"
        );
        assert!(
            e.contains("; also rig.toml:7: `[encoder.identity] device_type` = 0x00080192 names device profile 402"),
            "{e}"
        );
        let ok = "[drive.identity]\nvendor = 0x1234\ndevice_type = 0x00020192\n[encoder.identity]\nproduct = 7\n";
        let rig = Rig::from_text(Path::new("rig.toml"), ok).unwrap();
        assert_eq!(rig.identity.drive.vendor, Some(0x1234));
        assert_eq!(rig.identity.drive.device_type, Some(0x0002_0192));
        assert_eq!(rig.identity.encoder.product, Some(7));
        assert_eq!(rig.identity.encoder.vendor, None);
    }

    #[test]
    fn large_and_small_numbers_are_shown_in_exponent_notation() {
        assert_eq!(
            [
                num(1e300),
                num(1e9),
                num(999_999_999.0),
                num(0.025),
                num(1e-4),
                num(0.0),
                num(f64::NAN)
            ],
            ["1e300", "1e9", "999999999", "0.025", "1e-4", "0", "NaN"].map(String::from)
        );
    }
}
