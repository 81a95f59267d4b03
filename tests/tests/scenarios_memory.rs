//! The acceptance scenarios on the in-memory bus: driver and simulator in this process,
//! lockstep, exactly as `sea-scenario --bus mem` runs them.

use std::path::{Path, PathBuf};

use sea_acceptance::runner::{self, RunOptions, Target};
use sea_acceptance::scenario::Scenario;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn every_scenario_passes_on_the_memory_bus() {
    let scenarios = Scenario::all_in(&root().join("tests/scenarios")).unwrap();
    let mut outcomes: Vec<_> = scenarios
        .iter()
        .map(|s| runner::run(s, &root(), &Target::Memory, &RunOptions::default()).unwrap())
        .collect();
    runner::cross_check(&scenarios, &mut outcomes);
    let table = runner::table(&outcomes);
    let failed: Vec<_> = outcomes
        .iter()
        .filter(|o| !o.passed())
        .map(|o| &o.scenario)
        .collect();
    assert!(failed.is_empty(), "failed: {failed:?}\n{table}");
}

/// Lockstep makes a closed-loop run reproducible: two runs give the same recording,
/// line for line, except the two wall-clock timing columns.
#[test]
fn two_lockstep_runs_record_the_same_run() {
    let s = Scenario::from_file(&root().join("tests/scenarios/paper-hinf-0.6-chirp.toml")).unwrap();
    let dir = std::env::temp_dir().join(format!("sea-determinism-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut runs = Vec::new();
    for i in 0..2 {
        let opts = RunOptions {
            record: Some(dir.join(format!("run{i}.csv"))),
            ..RunOptions::default()
        };
        let o = runner::run(&s, &root(), &Target::Memory, &opts).unwrap();
        assert_eq!(o.report.records, Some((o.report.cycles, 0)));
        let text = std::fs::read_to_string(dir.join(format!("run{i}.csv"))).unwrap();
        let without_timing: Vec<String> = text
            .lines()
            .map(|l| l.split(',').take(13).collect::<Vec<_>>().join(","))
            .collect();
        runs.push(without_timing);
    }
    assert!(runs[0].len() > 10_000, "{} lines", runs[0].len());
    let first_difference = runs[0].iter().zip(&runs[1]).position(|(a, b)| a != b);
    assert_eq!(
        (runs[0].len(), first_difference),
        (runs[1].len(), None),
        "first differing line: {:?}",
        first_difference.map(|i| (&runs[0][i], &runs[1][i]))
    );
}
