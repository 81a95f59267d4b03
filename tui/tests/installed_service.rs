//! The installed service and the dashboard agree: the systemd unit serves the socket
//! where `sea-tui` looks for it, in a runtime directory its group can enter, is not
//! restarted after an input it cannot use (exit 2), and the shipped systemd-networkd
//! file brings can0 up at the rig's bit rate.

use std::path::Path;

fn read(rel: &str) -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The value of `key=` in `[section]` of a systemd ini file (continuation lines joined,
/// comments dropped).
fn ini(text: &str, section: &str, key: &str) -> Option<String> {
    let joined = text.replace("\\\n", " ");
    let mut in_section = false;
    for line in joined.lines().map(str::trim) {
        if line.starts_with('#') || line.is_empty() {
            continue;
        }
        if line.starts_with('[') {
            in_section = line == format!("[{section}]");
        } else if in_section
            && let Some((k, v)) = line.split_once('=')
            && k.trim() == key
        {
            return Some(v.trim().to_string());
        }
    }
    None
}

#[test]
fn the_unit_serves_the_socket_where_the_dashboard_looks() {
    let unit = read("driver/sea-driver.service");
    let exec = ini(&unit, "Service", "ExecStart").expect("ExecStart");
    let args: Vec<&str> = exec.split_whitespace().collect();
    let socket = args
        .windows(2)
        .find(|w| w[0] == "--socket")
        .map(|w| w[1])
        .expect("--socket in ExecStart");
    assert_eq!(socket, sea_tui::client::SYSTEM_SOCKET);
    // systemd makes /run/<RuntimeDirectory> for the service's user and group; group
    // members need x on it to reach the 0660 socket inside.
    let dir = ini(&unit, "Service", "RuntimeDirectory").expect("RuntimeDirectory");
    assert_eq!(
        Path::new(socket).parent(),
        Some(Path::new("/run").join(dir).as_path())
    );
    let mode = ini(&unit, "Service", "RuntimeDirectoryMode").expect("RuntimeDirectoryMode");
    let mode = u32::from_str_radix(&mode, 8).expect("octal mode");
    assert_eq!(
        mode & 0o050,
        0o050,
        "group r-x on the runtime directory: {mode:o}"
    );
    assert_eq!(ini(&unit, "Service", "Group").as_deref(), Some("sea"));
    // Exit 2 is an input the driver cannot use: a restart would fail the same way.
    assert_eq!(
        ini(&unit, "Service", "RestartPreventExitStatus").as_deref(),
        Some("2")
    );
    assert_eq!(
        ini(&unit, "Service", "Restart").as_deref(),
        Some("on-failure")
    );
}

#[test]
fn the_network_file_brings_can0_up_at_the_rigs_bit_rate() {
    let net = read("driver/80-can0.network");
    assert_eq!(ini(&net, "Match", "Name").as_deref(), Some("can0"));
    let rate: u32 = ini(&net, "CAN", "BitRate")
        .expect("[CAN] BitRate")
        .parse()
        .expect("a number");
    assert_eq!(rate, sea_rig::Rig::default().bitrate);
    let unit = read("driver/sea-driver.service");
    let exec = ini(&unit, "Service", "ExecStart").expect("ExecStart");
    assert!(exec.contains("--can can0"), "{exec}");
}
