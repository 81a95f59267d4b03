//! `sea-scenario --plot DIR`: each run's time-domain figure drawn from its recording,
//! with or without `--record-dir`.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "sea-scenario-plot-test-{}-{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A short scenario: the paper's controller on half a second of the chirp.
fn scenario(dir: &Path) -> PathBuf {
    let p = dir.join("short-chirp.toml");
    std::fs::write(
        &p,
        "description = \"the paper's 0.6 Ks controller, 0.5 s of the chirp\"\n\
         controller = \"controllers/paper-hinf-0.6.toml\"\n\
         allow_nonrobust = true\n\
         motion = \"chirp:0:6:1.0\"\n\
         duration_s = 0.5\n",
    )
    .unwrap();
    p
}

fn sea_scenario(args: &[&str]) -> std::process::Output {
    let root = root();
    let mut all = vec!["--root", root.to_str().unwrap()];
    all.extend(args);
    Command::new(env!("CARGO_BIN_EXE_sea-scenario"))
        .args(all)
        .output()
        .unwrap()
}

/// The trimmed text elements of the SVG at `path`, which must be well-formed XML.
fn texts(path: &Path) -> Vec<String> {
    let svg = std::fs::read_to_string(path).unwrap();
    let doc = roxmltree::Document::parse(&svg).unwrap();
    assert_eq!(doc.root_element().tag_name().name(), "svg");
    doc.descendants()
        .filter(|n| n.has_tag_name("text"))
        .map(|n| n.text().unwrap_or_default().trim().to_string())
        .collect()
}

fn check_figure(svg: &Path) {
    let t = texts(svg);
    let has = |s: &str| t.iter().any(|x| x == s);
    assert!(
        has("the paper's 0.6 Ks controller, 0.5 s of the chirp"),
        "{t:?}"
    );
    assert!(has("short-chirp"), "column title: {t:?}");
    for title in [
        "(a) Hand motion phi_h",
        "(b) Interaction torque tau_h over desired torque tau_d",
        "(c) Torque error e = tau_d - tau_h",
        "(d) Desired motor velocity omega_d",
        "Time (s)",
        "saturation +44 rad/s",
        "saturation -44 rad/s",
    ] {
        assert!(has(title), "{title}: {t:?}");
    }
    // The run drew something: (c)'s legend carries its max |e|, which is not zero.
    let e = t.iter().find(|x| x.starts_with("e, max |e| = ")).unwrap();
    assert!(!e.contains("= 0 Nm"), "{e}");
}

#[test]
fn plot_without_record_dir_draws_from_a_temporary_recording() {
    let d = scratch("tmp");
    let s = scenario(&d);
    let out = d.join("figs");
    let r = sea_scenario(&[s.to_str().unwrap(), "--plot", out.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(0), "{stderr}");
    let svg = out.join("short-chirp.svg");
    assert!(
        stderr.contains(&format!("wrote {}", svg.display())),
        "{stderr}"
    );
    check_figure(&svg);
    // Only the figure: the recording went to a temporary folder.
    let files: Vec<_> = std::fs::read_dir(&out).unwrap().collect();
    assert_eq!(files.len(), 1, "{files:?}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn plot_with_record_dir_keeps_the_recording_beside() {
    let d = scratch("rec");
    let s = scenario(&d);
    let (rec, out) = (d.join("rec"), d.join("figs"));
    let r = sea_scenario(&[
        s.to_str().unwrap(),
        "--record-dir",
        rec.to_str().unwrap(),
        "--plot",
        out.to_str().unwrap(),
    ]);
    assert_eq!(
        r.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    check_figure(&out.join("short-chirp.svg"));
    let csv = std::fs::read_to_string(rec.join("short-chirp.csv")).unwrap();
    // Half a second at 1 kHz, and the header.
    assert!(csv.lines().count() > 400, "{} lines", csv.lines().count());
    std::fs::remove_dir_all(&d).unwrap();
}
