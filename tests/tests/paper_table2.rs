//! The Table 2 generator on a short run: two scenarios of one second each (the paper's
//! PID and the shipped 3rd-order design at 0.6 Ks), run in lockstep on the in-memory
//! bus; the table shows each run's own metrics and the ordering verdict that follows
//! from them.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::Path;

use sea_acceptance::paper_table2::markdown;
use sea_acceptance::runner::{self, RunOptions, Target};
use sea_acceptance::scenario::Scenario;

#[test]
fn table2_shows_the_runs_and_judges_the_papers_ordering() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = std::env::temp_dir().join(format!("sea-table2-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut outcomes = Vec::new();
    for (stem, controller) in [
        ("table2-pid-0.6", "controllers/paper-pid.toml"),
        ("table2-order3-0.6", "controllers/tuned-order3-0.6.toml"),
        ("table2-pidf-0.6", "controllers/tuned-pidf-0.6.toml"),
        // Not a cell of the table: left out.
        ("pid-extra", "controllers/paper-pid.toml"),
    ] {
        let path = dir.join(format!("{stem}.toml"));
        std::fs::write(
            &path,
            format!(
                "description = \"short\"\ncontroller = \"{controller}\"\nzd_ratio = 0.6\nmotion = \"chirp:0:6:1.0\"\nduration_s = 1.0\n"
            ),
        )
        .unwrap();
        let s = Scenario::from_file(&path).unwrap();
        let opts = RunOptions::default();
        outcomes.push(runner::run(&s, &root, &Target::Memory, &opts).unwrap());
    }
    let md = markdown(&outcomes);
    let t = |i: usize| &outcomes[i].report.table2;
    // Each row carries the run's own numbers and the paper's beside them.
    let pid_row = format!(
        "| 0.6 Ks | PID | {:.4} | 0.0095 | {:.4} | 0.5241 |",
        t(0).max_abs_e_nm,
        t(0).sse_nm2
    );
    let hinf_row = format!(
        "| 0.6 Ks | H-inf | {:.4} | 0.0055 | {:.4} | 0.0561 |",
        t(1).max_abs_e_nm,
        t(1).sse_nm2
    );
    assert!(md.contains(&pid_row), "{pid_row} not in\n{md}");
    assert!(md.contains(&hinf_row), "{hinf_row} not in\n{md}");
    assert!(!md.contains("pid-extra"));
    // A cell without a run shows a dash, and an ordering it takes part in is not run.
    assert!(md.contains("| 0.9 Ks | PID | - | 0.0057 |"), "{md}");
    assert!(md.contains("0.9 Ks, max |e| (Nm): paper H-inf 0.0028 < PID 0.0057; not run"));
    // Where the runs exist, the verdict follows from their numbers: the paper's order
    // at 0.6 Ks is H-inf < H-inf-PID < PID.
    let (pid, hinf, pidf) = (t(0).max_abs_e_nm, t(1).max_abs_e_nm, t(2).max_abs_e_nm);
    let line = md
        .lines()
        .find(|l| l.starts_with("- 0.6 Ks, max |e| (Nm)"))
        .unwrap();
    let reproduced = hinf < pidf && pidf < pid;
    assert_eq!(
        line.contains("; reproduced ("),
        reproduced,
        "{line} for H-inf {hinf}, H-inf-PID {pidf}, PID {pid}"
    );
    assert_eq!(line.contains("NOT reproduced"), !reproduced, "{line}");
    std::fs::remove_dir_all(&dir).unwrap();
}
