//! Bus load of the cyclic traffic (SYNC, drive TPDO1 and TPDO2, encoder TPDO1, RPDO1)
//! per cycle and at 1 and 2 kHz on the rig's bit rate, without and with worst-case bit
//! stuffing. Prints a Markdown table.
//!
//! `cargo run --release -p sea-acceptance --example loop_bus_load`

use sea_canopen::frame::Frame;
use sea_rig::Rig;

fn main() {
    let rig = Rig::default();
    let bitrate = rig.bitrate;
    let frames = rig.cycle_frames();
    println!("| frame | data bytes | bits (no stuffing) | bits (worst-case stuffing) |");
    println!("|---|---|---|---|");
    for f in &frames {
        println!(
            "| 0x{:03X} | {} | {} | {} |",
            f.id(),
            f.data().len(),
            f.wire_bits_min(),
            f.wire_bits_max()
        );
    }
    let min: u32 = frames.iter().map(Frame::wire_bits_min).sum();
    let max: u32 = frames.iter().map(Frame::wire_bits_max).sum();
    println!("| per cycle | | {min} | {max} |");
    println!();
    println!(
        "| rate | bus load at {} kbit/s (no stuffing - worst case) | time on the wire per cycle (us) | share of the period |",
        bitrate / 1000
    );
    println!("|---|---|---|---|");
    for rate in [1000.0, 2000.0] {
        let lo = 100.0 * f64::from(min) * rate / f64::from(bitrate);
        println!(
            "| {rate} Hz | {lo:.1} - {:.1} % | {:.0} - {:.0} | |",
            rig.bus_load_percent(rate),
            1e6 * f64::from(min) / f64::from(bitrate),
            1e6 * f64::from(max) / f64::from(bitrate)
        );
    }
    println!();
    println!(
        "The rate at which the cyclic traffic alone fills the bus: {:.0} - {:.0} Hz.",
        f64::from(bitrate) / f64::from(max),
        f64::from(bitrate) / f64::from(min)
    );
}
