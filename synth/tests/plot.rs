//! `sea-synth plot` as a user runs it: recordings in, one well-formed SVG out with the
//! four panels of the paper's time-domain figures per recording; a recording it cannot
//! use is refused with exit status 2, naming the file and the column.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The driver's recorder header (driver/src/service/recorder.rs).
const HEADER: &str = "cycle,t_s,phi_h_rad,phi_m_rad,tau_h_nm,tau_d_nm,e_nm,omega_d_rad_s,phi_m_rate_rad_s,statusword,state,controller,flags,late_us,cycle_us,compute_us";

const PANEL_TITLES: [&str; 4] = [
    "(a) Hand motion phi_h",
    "(b) Interaction torque tau_h over desired torque tau_d",
    "(c) Torque error e = tau_d - tau_h",
    "(d) Desired motor velocity omega_d",
];
const AXIS_LABELS: [&str; 5] = [
    "phi_h (rad)",
    "torque (Nm)",
    "e (Nm)",
    "omega_d (rad/s)",
    "Time (s)",
];

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sea-plot-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn sea_synth(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sea-synth"))
        .args(args)
        .output()
        .unwrap()
}

/// Writes a recording of `n` cycles at 1 kHz in the driver's format: a 0-6 Hz chirp of
/// 1 rad, `tau_d = 0.6 Ks phi_h`, a small error, `omega_d` with peak `omega_peak`.
fn fixture(path: &Path, n: usize, omega_peak: f64) {
    let ks = 1.6;
    let mut s = String::from(HEADER);
    s.push('\n');
    for i in 0..n {
        let t = i as f64 * 1e-3;
        let phi = (std::f64::consts::PI * 0.6 * t * t).sin();
        let tau_d = 0.6 * ks * phi;
        let e = 0.005 * (std::f64::consts::TAU * 3.0 * t).sin();
        let omega = omega_peak * (std::f64::consts::TAU * 2.0 * t).cos();
        s += &format!(
            "{i},{t:.6},{phi:.9},0.0,{:.9},{tau_d:.9},{e:.9},{omega:.6},0.0,567,running,0,0,0.0,1000.0,2.50\n",
            tau_d - e
        );
    }
    std::fs::write(path, s).unwrap();
}

/// All text of the document, in order.
fn texts(doc: &roxmltree::Document) -> Vec<String> {
    doc.descendants()
        .filter(|n| n.has_tag_name("text"))
        .map(|n| n.text().unwrap_or_default().trim().to_string())
        .collect()
}

/// `sea-synth plot REC -o OUT EXTRA...`, which must succeed; the figure's texts.
fn plot_texts(rec: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut args = vec!["plot", rec.to_str().unwrap(), "-o", out.to_str().unwrap()];
    args.extend(extra);
    let r = sea_synth(&args);
    assert_eq!(
        r.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    let svg = std::fs::read_to_string(out).unwrap();
    texts(&roxmltree::Document::parse(&svg).unwrap())
}

fn count(texts: &[String], s: &str) -> usize {
    texts.iter().filter(|t| t.as_str() == s).count()
}

#[test]
fn plot_writes_well_formed_svg_with_four_panels_per_recording() {
    let d = scratch("two");
    let (a, b) = (d.join("paper-hinf-0.6.csv"), d.join("pid-0.6.csv"));
    fixture(&a, 400, 16.7);
    fixture(&b, 300, 24.0);
    let out = d.join("figs/compare.svg");
    let r = sea_synth(&[
        "plot",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--title",
        "Zd = 0.6 Ks: H-infinity & PID",
    ]);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(0), "{stderr}");
    assert!(stderr.contains("compare.svg"), "{stderr}");

    let svg = std::fs::read_to_string(&out).unwrap();
    // Well-formed XML (roxmltree parses only well-formed documents), an SVG root.
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg");
    assert_eq!(root.attribute("width"), Some("1600"), "two columns of 800");
    let t = texts(&doc);
    assert_eq!(count(&t, "Zd = 0.6 Ks: H-infinity & PID"), 1);
    // One column per recording, titled by its file stem.
    assert_eq!(count(&t, "paper-hinf-0.6"), 1);
    assert_eq!(count(&t, "pid-0.6"), 1);
    for title in PANEL_TITLES {
        assert_eq!(count(&t, title), 2, "{title}");
    }
    for label in AXIS_LABELS {
        assert_eq!(count(&t, label), 2, "{label}");
    }
    // The saturation lines of (d) at the paper's 44 rad/s; each run's own peaks.
    assert_eq!(count(&t, "saturation +44 rad/s"), 2);
    assert_eq!(count(&t, "saturation -44 rad/s"), 2);
    assert_eq!(count(&t, "omega_d, max |omega_d| = 16.7 rad/s"), 1);
    assert_eq!(count(&t, "omega_d, max |omega_d| = 24.0 rad/s"), 1);
    assert_eq!(count(&t, "e, max |e| = 0.00500 Nm"), 2);
    // Curves were drawn: polylines of more than a few points (simplified to what
    // shows, so not one per sample): phi_h, tau_h, e and omega_d in the curves'
    // colour and tau_d in its own, in each of two columns.
    let curves = |stroke: &str| {
        doc.descendants()
            .filter(|n| n.has_tag_name("polyline") && n.attribute("stroke") == Some(stroke))
            .filter(|n| n.attribute("points").unwrap().split_whitespace().count() > 20)
            .count()
    };
    assert_eq!(curves("#1F64B4"), 8, "phi_h, tau_h, e, omega_d");
    assert_eq!(curves("#E67800"), 2, "tau_d");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn plot_takes_the_saturation_from_the_flag_or_the_plant_file() {
    let d = scratch("sat");
    let rec = d.join("run.csv");
    fixture(&rec, 200, 10.0);
    let svg_of = |args: &[&str]| plot_texts(&rec, &d.join("fig.svg"), args);
    let t = svg_of(&["--omega-max", "30"]);
    assert_eq!(count(&t, "saturation +30 rad/s"), 1);
    let plant = d.join("plant.toml");
    std::fs::write(&plant, "omega_max_rad_s = 8.5\n").unwrap();
    // omega_d peaks at 10 > 8.5: the legend says the saturation is reached.
    let t = svg_of(&["--plant", plant.to_str().unwrap()]);
    assert_eq!(count(&t, "saturation +8.5 rad/s"), 1, "{t:?}");
    assert_eq!(
        count(&t, "omega_d, max |omega_d| = 10.0 rad/s, saturated"),
        1,
        "{t:?}"
    );
    // The flag wins over the file.
    let t = svg_of(&["--plant", plant.to_str().unwrap(), "--omega-max", "12"]);
    assert_eq!(count(&t, "saturation +12 rad/s"), 1, "{t:?}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn plot_refuses_a_recording_without_a_column_naming_file_and_column() {
    let d = scratch("missing");
    let good = d.join("good.csv");
    fixture(&good, 50, 1.0);
    // The same recording without its e_nm column.
    let text = std::fs::read_to_string(&good).unwrap();
    let cut: String = text
        .lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f.remove(6);
            f.join(",") + "\n"
        })
        .collect();
    assert!(cut.starts_with("cycle,t_s,phi_h_rad,phi_m_rad,tau_h_nm,tau_d_nm,omega_d_rad_s"));
    let bad = d.join("no-error.csv");
    std::fs::write(&bad, cut).unwrap();
    let out = d.join("fig.svg");
    let r = sea_synth(&[
        "plot",
        good.to_str().unwrap(),
        bad.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("no-error.csv"), "{stderr}");
    assert!(stderr.contains("no column `e_nm`"), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "one line: {stderr}");
    assert!(!out.exists(), "nothing written");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn plot_refuses_missing_files_bad_values_and_no_recording() {
    let d = scratch("refuse");
    let out = d.join("fig.svg");
    let o = out.to_str().unwrap();
    let missing = d.join("missing.csv");
    let r = sea_synth(&["plot", missing.to_str().unwrap(), "-o", o]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("missing.csv"));

    let rec = d.join("run.csv");
    fixture(&rec, 20, 1.0);
    let r = sea_synth(&["plot", rec.to_str().unwrap(), "-o", o, "--omega-max", "0"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("--omega-max 0: give a positive number"));

    let text = std::fs::read_to_string(&rec)
        .unwrap()
        .replacen(",0.001000,", ",soon,", 1);
    std::fs::write(&rec, text).unwrap();
    let r = sea_synth(&["plot", rec.to_str().unwrap(), "-o", o]);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("line 3, column `t_s`: `soon`"), "{stderr}");

    // No recording at all: a usage error (clap's exit 2).
    let r = sea_synth(&["plot", "-o", o]);
    assert_eq!(r.status.code(), Some(2));
    assert!(!out.exists());
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn plot_draws_the_running_records_unless_all_states_are_asked_for() {
    let d = scratch("states");
    let rec = d.join("run.csv");
    fixture(&rec, 200, 10.0);
    // The stop after the run: the loop ramps down, e jumps; Table 2 does not count it.
    let mut text = std::fs::read_to_string(&rec).unwrap();
    text += "200,0.200000,0.0,0.0,0.03,0.0,-0.03,0.0,0.0,567,quick_stop,0,0,0.0,1000.0,2.50\n";
    std::fs::write(&rec, text).unwrap();
    let out = d.join("fig.svg");
    let max_e = |extra: &[&str]| {
        let t = plot_texts(&rec, &out, extra);
        t.into_iter().find(|x| x.starts_with("e, max |e|")).unwrap()
    };
    assert_eq!(max_e(&[]), "e, max |e| = 0.00500 Nm");
    assert_eq!(max_e(&["--all-states"]), "e, max |e| = 0.0300 Nm");
    std::fs::remove_dir_all(&d).unwrap();
}
