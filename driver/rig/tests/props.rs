//! Property tests of the rig file loader on bad input: arbitrary bytes, TOML-like text,
//! and mutations of a rig file that sets every key (the README's defaults, with a plant
//! file beside it) and of the simulator's `vcan-sim/rig.toml`. Each load never panics,
//! returns within 10 s, and is `Ok` or an error naming the rig file (or the plant file
//! its `plant` key names). Cases: `PROPTEST_CASES`; failures found are kept in
//! `props.proptest-regressions` beside this file and as plain tests below.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

#[path = "../../../synth/tests/support/file_props.rs"]
mod file_props;

use std::path::{Path, PathBuf};

use file_props::*;
use proptest::prelude::*;
use sea_rig::Rig;

/// Every key of the rig file, at the README's defaults, and a plant file.
const FULL_RIG: &str = r#"plant = "plant.toml"
rate_hz = 1000.0
min_env_damping = 1.0
[drive]
node_id = 1
increments_per_rev = 2000
direction = -1
heartbeat_ms = 100
rpdo_timeout_ms = 20
heartbeat_consumer_ms = 150
required = ["consumer_heartbeat", "quick_stop_option"]
[drive.pdo]
tpdo1 = [0x60410010, 0x60640020]
tpdo2 = [0x606C0020]
rpdo1 = [0x60400010, 0x60FF0020]
[[drive.sdo]]
index = 0x2000
subindex = 0
size = 2
value = 20
deadline_ms = true
[encoder]
node_id = 2
heartbeat_ms = 100
[encoder.pdo]
tpdo1 = [0x60040020]
[bus]
sync_cob_id = 0x080
bitrate = 1000000
heartbeat_timeout_periods = 3
master_id = 0x7F
master_heartbeat_ms = 50
missing_tpdo_ms = 3
[quick_stop]
deceleration_rpm_s = 500000
standstill_rpm = 20
standstill_ms = 10
timeout_margin_ms = 200
"#;

const PLANT: &str =
    "ks_nm_per_rad = 0.0484\ngear_ratio = 14.0\n[g1]\nnum = [-2.1]\nden = [0.02, 1.0, 0.0]\n";

fn seeds() -> Vec<String> {
    let sim = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../vcan-sim/rig.toml");
    vec![FULL_RIG.to_string(), std::fs::read_to_string(sim).unwrap()]
}

/// The directory of one property, with the plant file the full rig names.
fn dir(name: &str) -> PathBuf {
    let d = case_dir(name);
    std::fs::write(d.join("plant.toml"), PLANT).unwrap();
    d
}

/// The file a `plant = "..."` line of `text` names, relative to `dir`.
fn plant_named(dir: &Path, text: &str) -> Option<PathBuf> {
    text.lines().find_map(|l| {
        let rest = l
            .trim_start()
            .strip_prefix("plant")?
            .trim_start()
            .strip_prefix('=')?;
        let v = rest.trim().strip_prefix('"')?;
        Some(dir.join(&v[..v.find('"')?]))
    })
}

/// One case: write `bytes`, load them under the hang detector, check the result.
fn check(dir: &Path, bytes: &[u8]) -> Result<(), TestCaseError> {
    let path = write_case(dir, "rig", bytes);
    let p = path.clone();
    let result = bounded(move || {
        Rig::from_file(&p).map(|rig| {
            // What the driver and the simulator compute from a rig at start-up.
            let _ = (rig.dt_s(), rig.node_ids(), rig.heartbeat_ms());
            let _ = (
                rig.target_rpm(44.0),
                rig.position_inc(1.0),
                rig.position_um(1.0),
            );
            let _ = rig.quick_stop.timeout_ms(3000.0);
        })
    })
    .map_err(|e| {
        let text = String::from_utf8_lossy(bytes);
        TestCaseError::fail(format!("{e}; the file:\n{text:.2000}"))
    })?;
    if let Err(e) = result {
        let text = String::from_utf8_lossy(bytes);
        let plant = plant_named(dir, &text);
        let mut files = vec![path.as_path()];
        files.extend(plant.as_deref());
        assert_names_file(&e.to_string(), &files)?;
    }
    let _ = std::fs::remove_file(&path);
    Ok(())
}

proptest! {
    #![proptest_config(config(DEFAULT_CASES * 2))]

    #[test]
    fn rig_mutations_load_or_fail_cleanly(
        seed in any::<prop::sample::Index>(),
        edits in prop::collection::vec(mutation(), 1..5),
    ) {
        let seeds = seeds();
        let text = mutate(&seeds[seed.index(seeds.len())], &edits);
        check(&dir("rig-mut"), text.as_bytes())?;
    }

    #[test]
    fn rig_bytes_load_or_fail_cleanly(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        check(&dir("rig-bytes"), &bytes)?;
    }

    #[test]
    fn rig_tomlish_loads_or_fails_cleanly(text in tomlish()) {
        check(&dir("rig-text"), text.as_bytes())?;
    }
}

/// Found by hand while writing these properties (the mutations name `/dev/zero` but
/// reach the `plant` key rarely): the plant file was read whole, and `/dev/zero` never
/// ends, so the load took all memory. Now every project file is read up to 1 MiB.
#[test]
fn an_endless_plant_file_is_refused() {
    let d = dir("endless");
    let path = write_case(&d, "rig", b"plant = \"/dev/zero\"\n");
    let e = bounded(move || Rig::from_file(&path))
        .unwrap()
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("/dev/zero: ") && e.contains("longer than"),
        "{e}"
    );
}

#[test]
fn the_seeds_are_valid() {
    let d = dir("seeds");
    for text in seeds() {
        Rig::from_file(&write_case(&d, "rig", text.as_bytes())).unwrap();
    }
}
