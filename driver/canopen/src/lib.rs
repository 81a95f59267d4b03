//! `sea-canopen`: the thin CANopen layer (CiA 301) shared by the driver, as NMT master
//! and SYNC producer, and the simulator, as the drive and encoder slaves: the CAN frame,
//! the bus (SocketCAN and in-memory), COB-IDs of the predefined connection set, object
//! dictionary addresses, NMT, SDO (expedited, segmented, abort), the rig's PDO payloads,
//! heartbeat, EMCY and the CiA 402 drive state machine. Everything is little-endian, as CANopen is.
#![deny(missing_docs)]

pub mod bus;
pub mod cia402;
pub mod cob;
pub mod emcy;
pub mod frame;
pub mod nmt;
pub mod od;
pub mod pdo;
pub mod sdo;
