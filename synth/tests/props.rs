//! Property tests of the sea-synth file loaders (controller, requirements, plant) on bad
//! input: arbitrary bytes, TOML-like text, and mutations of valid files (the shipped
//! controllers; a full requirements and plant file). Each load never panics, returns
//! within 10 s, and is `Ok` or an error that names the file. A controller that loads is
//! also realized, discretized at 1 kHz and analysed as `sea-synth analyze` does, under
//! the same bounds. Cases: `PROPTEST_CASES` (default in `support/file_props.rs`); the
//! failures found are kept as proptest seeds in `props.proptest-regressions` and as
//! whole inputs in `regression_inputs_load_or_fail_cleanly`.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

#[path = "support/file_props.rs"]
mod file_props;

use std::path::{Path, PathBuf};

use file_props::*;
use proptest::prelude::*;
use sea_synth::analysis::{AnalysisOptions, analyze};
use sea_synth::controller::Controller;
use sea_synth::plant::SeaPlant;
use sea_synth::requirements::Requirements;

/// The analysis has a 10 s chirp to simulate: fewer cases than the plain loaders (and
/// a quarter of `PROPTEST_CASES`).
const CONTROLLER_CASES: u32 = 48;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The shipped controllers' texts.
fn controllers() -> Vec<String> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(repo().join("controllers"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    paths.sort();
    assert!(paths.len() >= 3, "the shipped controllers are missing");
    paths
        .iter()
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect()
}

/// Every key of a requirements file, at the paper's values.
const REQUIREMENTS: &str = "\
gamma_1 = 0.016
gamma_2 = 44.0
gamma_3 = 0.03
gamma_4 = 100.0
gamma_5 = 0.3
gamma_6 = 1000.0
w_e_hz = 6.0
w_u_hz = 6.0
w_n_hz = 20.0
passivity_tol = 0.000001
min_env_damping = 1.0

[weight_e]
m = 2.0
a = 0.1
wb_hz = 6.0
";

/// Every key of a plant file, at the paper's values.
const PLANT: &str = "\
ks_nm_per_rad = 0.0484
spring_n_per_m = 1209.0
winch_radius_m = 0.006325
gear_ratio = 14.0
omega_max_rad_s = 44.0

[g1]
num = [-2.1]
den = [0.02, 1.0, 0.0]
";

/// Loads a controller file as `sea-synth analyze` does and analyses what loads: the
/// error text, or `Ok`.
fn load_controller(path: &Path) -> Result<(), String> {
    let c = Controller::from_file(path).map_err(|e| e.to_string())?;
    // Past the loader, nothing may panic or hang either; an error is fine here.
    let _ = c.realize();
    let _ = c.discrete_at(1000.0).realize();
    let req = Requirements::paper(c.zd_ratio);
    let _ = analyze(
        &SeaPlant::default(),
        &c,
        c.zd_ratio,
        &req,
        &AnalysisOptions::default(),
    );
    Ok(())
}

fn load_requirements(path: &Path) -> Result<(), String> {
    Requirements::paper(0.6)
        .apply_file(path)
        .map_err(|e| e.to_string())
}

fn load_plant(path: &Path) -> Result<(), String> {
    let p = SeaPlant::from_file(path).map_err(|e| e.to_string())?;
    let _ = p.g1_state_space();
    Ok(())
}

/// One case: write `bytes`, load them under the hang detector, check the result.
fn check(
    dir: &Path,
    bytes: &[u8],
    load: fn(&Path) -> Result<(), String>,
) -> Result<(), TestCaseError> {
    let path = write_case(dir, "case", bytes);
    let p = path.clone();
    let result = bounded(move || load(&p)).map_err(|e| {
        let text = String::from_utf8_lossy(bytes);
        TestCaseError::fail(format!("{e}; the file:\n{text:.2000}"))
    })?;
    if let Err(message) = result {
        assert_names_file(&message, &[&path])?;
    }
    let _ = std::fs::remove_file(&path);
    Ok(())
}

proptest! {
    #![proptest_config(config_scaled(CONTROLLER_CASES, 4))]

    #[test]
    fn controller_mutations_load_or_fail_cleanly(
        seed in any::<prop::sample::Index>(),
        edits in prop::collection::vec(mutation(), 1..5),
    ) {
        let seeds = controllers();
        let text = mutate(&seeds[seed.index(seeds.len())], &edits);
        check(&case_dir("controller-mut"), text.as_bytes(), load_controller)?;
    }
}

proptest! {
    #![proptest_config(config(DEFAULT_CASES))]

    #[test]
    fn controller_bytes_load_or_fail_cleanly(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        check(&case_dir("controller-bytes"), &bytes, load_controller)?;
    }

    #[test]
    fn controller_tomlish_loads_or_fails_cleanly(text in tomlish()) {
        check(&case_dir("controller-text"), text.as_bytes(), load_controller)?;
    }

    #[test]
    fn requirements_mutations_apply_or_fail_cleanly(
        edits in prop::collection::vec(mutation(), 1..5),
    ) {
        let text = mutate(REQUIREMENTS, &edits);
        check(&case_dir("req-mut"), text.as_bytes(), load_requirements)?;
    }

    #[test]
    fn requirements_bytes_apply_or_fail_cleanly(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        check(&case_dir("req-bytes"), &bytes, load_requirements)?;
    }

    #[test]
    fn plant_mutations_load_or_fail_cleanly(edits in prop::collection::vec(mutation(), 1..5)) {
        let text = mutate(PLANT, &edits);
        check(&case_dir("plant-mut"), text.as_bytes(), load_plant)?;
    }

    #[test]
    fn plant_bytes_load_or_fail_cleanly(text in tomlish()) {
        check(&case_dir("plant-text"), text.as_bytes(), load_plant)?;
    }
}

/// The inputs the properties found, replayed whatever the generators become (the
/// proptest seeds in `props.proptest-regressions` replay only with today's generators).
#[test]
fn regression_inputs_load_or_fail_cleanly() {
    let dir = case_dir("regressions");
    let shipped =
        |name: &str| std::fs::read_to_string(repo().join("controllers").join(name)).unwrap();
    let set = |text: &str, key: &str, value: &str| -> String {
        text.lines()
            .map(|l| {
                if l.starts_with(&format!("{key} =")) {
                    format!("{key} = {value}")
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n")
    };
    // A huge desired stiffness: the Hamiltonian's Schur iteration never converged
    // (nalgebra's `complex_eigenvalues` has no bound), `analyze` hung.
    let cases = [
        set(
            &shipped("tuned-order3-0.3.toml"),
            "zd_ratio",
            "4.47955787627793e169",
        ),
        // A PID filter's time constant near f64::MAX: Tustin's map multiplied it by
        // 2 rate before making the result monic, overflowed, and the loader's promise
        // that a loaded controller discretizes panicked on the NaN.
        set(&shipped("paper-hinf-pid-0.6.toml"), "tf", "1e308"),
    ];
    for text in cases {
        let path = write_case(&dir, "regression", text.as_bytes());
        let p = path.clone();
        match bounded(move || load_controller(&p)) {
            Ok(Ok(())) => {}
            Ok(Err(message)) => assert!(message.contains(&path.display().to_string()), "{message}"),
            Err(e) => panic!("{e}: {text}"),
        }
    }
}

/// The seeds themselves load: the mutations start from valid files.
#[test]
fn the_seeds_are_valid() {
    let dir = case_dir("seeds");
    for text in controllers() {
        let p = write_case(&dir, "controller", text.as_bytes());
        Controller::from_file(&p).unwrap();
    }
    let p = write_case(&dir, "requirements", REQUIREMENTS.as_bytes());
    load_requirements(&p).unwrap();
    let p = write_case(&dir, "plant", PLANT.as_bytes());
    load_plant(&p).unwrap();
}
