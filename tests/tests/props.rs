//! Property tests of the scenario file loader on bad input: arbitrary bytes, TOML-like
//! text, and mutations of the shipped `tests/scenarios/*.toml`. Each load never panics,
//! returns within 10 s, and is `Ok` or an error naming the file; a scenario that loads
//! also has its motion parsed, as the runner does before it opens a bus. Cases:
//! `PROPTEST_CASES`; failures found are kept in `props.proptest-regressions` beside
//! this file.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

#[path = "../../synth/tests/support/file_props.rs"]
mod file_props;

use std::path::{Path, PathBuf};

use file_props::*;
use proptest::prelude::*;
use sea_acceptance::scenario::Scenario;
use vcan_sim::motion::Motion;

fn seeds() -> Vec<String> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    paths.sort();
    assert!(paths.len() >= 5, "the shipped scenarios are missing");
    paths
        .iter()
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect()
}

/// One case: write `bytes`, load them under the hang detector, check the result.
fn check(dir: &Path, bytes: &[u8]) -> Result<(), TestCaseError> {
    let path = write_case(dir, "scenario", bytes);
    let p = path.clone();
    let result = bounded(move || {
        Scenario::from_file(&p).map(|s| {
            let _ = s.motion.parse::<Motion>();
        })
    })
    .map_err(|e| {
        let text = String::from_utf8_lossy(bytes);
        TestCaseError::fail(format!("{e}; the file:\n{text:.2000}"))
    })?;
    if let Err(e) = result {
        assert_names_file(&e.to_string(), &[&path])?;
    }
    let _ = std::fs::remove_file(&path);
    Ok(())
}

proptest! {
    #![proptest_config(config(DEFAULT_CASES * 2))]

    #[test]
    fn scenario_mutations_load_or_fail_cleanly(
        seed in any::<prop::sample::Index>(),
        edits in prop::collection::vec(mutation(), 1..5),
    ) {
        let seeds = seeds();
        let text = mutate(&seeds[seed.index(seeds.len())], &edits);
        check(&case_dir("scenario-mut"), text.as_bytes())?;
    }

    #[test]
    fn scenario_bytes_load_or_fail_cleanly(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        check(&case_dir("scenario-bytes"), &bytes)?;
    }

    #[test]
    fn scenario_tomlish_loads_or_fails_cleanly(text in tomlish()) {
        check(&case_dir("scenario-text"), text.as_bytes())?;
    }
}

#[test]
fn the_seeds_are_valid() {
    let d = case_dir("scenario-seeds");
    for text in seeds() {
        let s = Scenario::from_file(&write_case(&d, "scenario", text.as_bytes())).unwrap();
        s.motion.parse::<Motion>().unwrap();
    }
}
