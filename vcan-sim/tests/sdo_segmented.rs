//! Segmented SDO transfers (CiA 301 7.2.4.3) between the driver's SDO client and the
//! simulator's server on the in-memory bus, and the client's abort on a timeout as a
//! third endpoint sees it.

use std::time::Duration;

use sea_canopen::bus::{Bus, Incoming, MemoryBus};
use sea_canopen::frame::Frame;
use sea_canopen::nmt::NmtCommand;
use sea_canopen::od;
use sea_canopen::sdo::{AbortCode, Request, SdoClient, SdoError};
use vcan_sim::dictionary::{DEVICE_NAME, DRIVE_NAME, ENCODER_NAME, SOFTWARE_VERSION, TEST_STRING};
use vcan_sim::{SimConfig, SimThread, Simulator};

fn start(bus: Box<dyn Bus>) -> SimThread {
    let sim = Simulator::new(
        bus,
        SimConfig {
            rig: vcan_sim::rig(),
            ..SimConfig::default()
        },
    )
    .expect("the simulator's rig is valid");
    SimThread::spawn(sim, "vcan-sim").expect("a thread")
}

/// Every frame `bus` holds now.
fn drain(bus: &mut dyn Bus) -> Vec<Frame> {
    std::iter::from_fn(|| match bus.recv(Duration::from_millis(20)) {
        Ok(Some(Incoming::Frame(f))) => Some(f),
        _ => None,
    })
    .collect()
}

/// The device names (28 and 37 bytes) and the software version upload in segments; a
/// 40-byte string downloads in 6 segments and reads back; the same string within 4
/// bytes goes expedited; beyond 64 bytes the server aborts with 0x06070012.
#[test]
fn segmented_upload_and_download_against_the_simulator() {
    let (mut bus, sim_end) = MemoryBus::pair();
    let sim = start(Box::new(sim_end));
    let sdo = SdoClient::default();
    let mut other = |_| {};
    assert_eq!(
        sdo.read_string(&mut bus, 1, DEVICE_NAME, &mut other)
            .unwrap(),
        DRIVE_NAME
    );
    assert_eq!(
        sdo.read_string(&mut bus, 2, DEVICE_NAME, &mut other)
            .unwrap(),
        ENCODER_NAME
    );
    assert_eq!(
        sdo.read_string(
            &mut bus,
            1,
            vcan_sim::dictionary::SOFTWARE_VERSION_OBJECT,
            &mut other
        )
        .unwrap(),
        SOFTWARE_VERSION
    );
    let text = b"left-hand rig, cable 3, recalibrated 12/24";
    sdo.write_bytes(&mut bus, 1, TEST_STRING, text, &mut other)
        .unwrap();
    assert_eq!(
        sdo.read_bytes(&mut bus, 1, TEST_STRING, &mut other)
            .unwrap(),
        text
    );
    sdo.write_bytes(&mut bus, 1, TEST_STRING, b"ok", &mut other)
        .unwrap();
    assert_eq!(
        sdo.read_string(&mut bus, 1, TEST_STRING, &mut other)
            .unwrap(),
        "ok"
    );
    let e = sdo
        .write_bytes(&mut bus, 1, TEST_STRING, &[b'x'; 65], &mut other)
        .unwrap_err();
    assert!(
        matches!(e, SdoError::Abort { code, .. } if code == AbortCode::LENGTH_TOO_HIGH),
        "{e:?}"
    );
    // A number still reads expedited after the segmented transfers.
    assert_eq!(
        sdo.read(&mut bus, 1, od::PRODUCT_CODE, &mut other)
            .unwrap()
            .as_u32(),
        vcan_sim::dictionary::DRIVE_PRODUCT
    );
    drop(bus);
    sim.stop().unwrap();
}

/// A stopped node answers no SDO (CiA 301): the client gives up after its timeout and
/// sends abort 0x05040000 at the object, which a third endpoint sees on the bus.
#[test]
fn the_client_aborts_on_a_timeout() {
    let mut ends = MemoryBus::with_endpoints(3);
    let mut observer = ends.pop().unwrap();
    let sim = start(Box::new(ends.pop().unwrap()));
    let mut bus = ends.pop().unwrap();
    bus.send(&NmtCommand::Stop.frame(1)).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    drain(&mut observer);
    let sdo = SdoClient {
        timeout: Duration::from_millis(200),
    };
    let e = sdo
        .read_string(&mut bus, 1, DEVICE_NAME, &mut |_| {})
        .unwrap_err();
    assert!(matches!(e, SdoError::Timeout { node: 1, .. }), "{e:?}");
    let sdo_frames: Vec<Request> = drain(&mut observer)
        .iter()
        .filter(|f| f.id() == 0x601)
        .filter_map(|f| Request::decode(f.data()))
        .collect();
    assert_eq!(
        sdo_frames,
        [
            Request::Upload(DEVICE_NAME),
            Request::Abort(DEVICE_NAME, AbortCode::TIMEOUT)
        ]
    );
    drop(bus);
    sim.stop().unwrap();
}
