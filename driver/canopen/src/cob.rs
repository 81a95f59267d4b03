//! COB-IDs of the predefined connection set (CiA 301, 7.3.3) for node `id` (1..=127).

/// NMT node control, from the master.
pub const NMT: u16 = 0x000;
/// SYNC (default COB-ID; the rig file can move it).
pub const SYNC: u16 = 0x080;
/// EMCY of node `id`.
pub const fn emcy(id: u8) -> u16 {
    0x080 + id as u16
}
/// The node whose EMCY COB-ID `cob_id` is, if it is one (0x081..=0x0FF).
pub const fn emcy_node(cob_id: u16) -> Option<u8> {
    if cob_id > emcy(0) && cob_id <= emcy(127) {
        Some((cob_id - emcy(0)) as u8)
    } else {
        None
    }
}
/// TPDO1 of node `id` (node to master).
pub const fn tpdo1(id: u8) -> u16 {
    0x180 + id as u16
}
/// TPDO2 of node `id`.
pub const fn tpdo2(id: u8) -> u16 {
    0x280 + id as u16
}
/// RPDO1 of node `id` (master to node).
pub const fn rpdo1(id: u8) -> u16 {
    0x200 + id as u16
}
/// SDO server to client (response) of node `id`.
pub const fn sdo_tx(id: u8) -> u16 {
    0x580 + id as u16
}
/// SDO client to server (request) to node `id`.
pub const fn sdo_rx(id: u8) -> u16 {
    0x600 + id as u16
}
/// NMT error control (heartbeat, boot-up) of node `id`.
pub const fn heartbeat(id: u8) -> u16 {
    0x700 + id as u16
}
