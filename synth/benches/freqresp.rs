//! Closed-loop frequency response and band peaks of the paper's 0.6 Ks H-infinity loop.
//!
//! `cargo bench -p sea-synth --bench freqresp -- --noplot`. `bench/run-freqresp` runs
//! this and `bench/python_control_freqresp.py` (python-control on the same loop and
//! grid) in one go and prints the ratios; see `BENCHMARKS.md`.
//!
//! Benchmarks (criterion IDs):
//! - `freqresp_10k_siso`, `freqresp_10k_mimo`: build a [`FrequencyResponse`] of
//!   `phi_h -> tau_h` (SISO) or of the 3x3 loop `[phi_h, d, n] -> [tau_h, e, u]` and
//!   evaluate it at 10,000 log-spaced frequencies from 0.01 Hz to 1 kHz with the batch
//!   calls `siso_many` / `at_many` into one output buffer (as python-control returns
//!   one array).
//! - `freqresp_10k_siso_per_point`, `freqresp_10k_mimo_per_point`: the same with one
//!   `siso(w)` / `at(w)` call per frequency (`at` returns a `DMatrix` each time).
//! - `peak_<spec>`: [`band_peak_improper`] (default [`PeakOptions`]) of each
//!   requirement's transfer ([`spec_transfer`], formed outside the timed loop) over its
//!   band.
//! - `analyze_full`: the whole [`analyze`] with default options (includes a 10 s chirp
//!   simulated at 1e-4 s).
//!
//! With `SEA_FREQRESP_REFERENCE=<file>` set, the bench first writes the loop's response
//! at a few grid frequencies and every requirement's transfer value and peak there, as
//! JSON: the Python script checks its own loop against those numbers.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::hint::black_box;
use std::time::Duration;

use criterion::Criterion;
use num_complex::Complex64;
use sea_synth::analysis::{AnalysisOptions, analyze, spec_transfer};
use sea_synth::closed_loop::{ClosedLoop, Input, Output};
use sea_synth::controller::Controller;
use sea_synth::lti::{FrequencyResponse, ImproperStateSpace};
use sea_synth::norms::{PeakOptions, band_peak_improper, log_grid_rad_s};
use sea_synth::plant::SeaPlant;
use sea_synth::requirements::{Requirements, SpecKind};
use serde_json::{Value, json};

const CONTROLLER: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../controllers/paper-hinf-0.6.toml"
);

/// The grid of the issue: 10,000 points, 0.01 Hz .. 1 kHz.
const GRID_LO_HZ: f64 = 0.01;
const GRID_HI_HZ: f64 = 1000.0;
const GRID_POINTS: usize = 10_000;

/// Grid indices at which the reference values are written (spread over the grid, one
/// near the 12 Hz resonance, one near the 6 Hz and 20 Hz band edges).
const CHECK_INDICES: [usize; 10] = [0, 1200, 3000, 4500, 5550, 6158, 6600, 8000, 9000, 9999];

struct Setup {
    plant: SeaPlant,
    controller: Controller,
    req: Requirements,
    cl: ClosedLoop,
    grid: Vec<f64>,
}

fn setup() -> Setup {
    let plant = SeaPlant::default();
    let controller = Controller::from_file(std::path::Path::new(CONTROLLER))
        .unwrap_or_else(|e| panic!("reading the controller: {e}"));
    let req = Requirements::paper(controller.zd_ratio);
    let cl = ClosedLoop::new(&plant, &controller).expect("the paper's loop closes");
    let grid = log_grid_rad_s(GRID_LO_HZ, GRID_HI_HZ, GRID_POINTS);
    Setup {
        plant,
        controller,
        req,
        cl,
        grid,
    }
}

fn spec_systems(s: &Setup) -> Vec<(SpecKind, sea_synth::norms::Band, ImproperStateSpace)> {
    s.req
        .specs()
        .into_iter()
        .map(|spec| {
            let sys = spec_transfer(&s.cl, &s.req, spec.kind).expect("spec transfer");
            (spec.kind, spec.band, sys)
        })
        .collect()
}

fn finite_or_null(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

/// Writes the reference values the Python script checks itself against.
fn write_reference(s: &Setup, path: &str) {
    let ws: Vec<f64> = CHECK_INDICES.iter().map(|&i| s.grid[i]).collect();
    let fr = FrequencyResponse::improper(&s.cl.sys);
    let mimo: Vec<Value> = ws
        .iter()
        .map(|&w| {
            let g = fr.at(w);
            let rows: Vec<Value> = (0..g.nrows())
                .map(|i| {
                    let row: Vec<Value> = (0..g.ncols())
                        .map(|j| json!([g[(i, j)].re, g[(i, j)].im]))
                        .collect();
                    Value::Array(row)
                })
                .collect();
            Value::Array(rows)
        })
        .collect();
    let opts = PeakOptions::default();
    let specs: serde_json::Map<String, Value> = spec_systems(s)
        .into_iter()
        .map(|(kind, band, sys)| {
            let p = band_peak_improper(&sys, band, &opts).expect("band peak");
            let fr = FrequencyResponse::improper(&sys);
            let values: Vec<Value> = ws
                .iter()
                .map(|&w| {
                    let v: Complex64 = fr.siso(w);
                    json!([v.re, v.im])
                })
                .collect();
            (
                kind.name().to_string(),
                json!({
                    "transfer": kind.transfer(),
                    "band_rad_s": [band.lo_rad_s, finite_or_null(band.hi_rad_s)],
                    "peak": finite_or_null(p.gain),
                    "peak_w_rad_s": finite_or_null(p.w_rad_s),
                    "values": values,
                }),
            )
        })
        .collect();
    let we = &s.req.weight_e;
    let doc = json!({
        "controller": CONTROLLER,
        "zd_ratio": s.controller.zd_ratio,
        "ks_nm_per_rad": s.plant.ks_nm_per_rad,
        "g1": {"num": s.plant.g1.num, "den": s.plant.g1.den},
        "weight_e": {"m": we.m, "a": we.a, "wb_hz": we.wb_hz},
        "spec_order": SpecKind::ALL.map(SpecKind::name),
        "order": s.cl.sys.proper.order(),
        "inputs": ["phi_h", "d", "n"],
        "outputs": ["tau_h", "e", "u"],
        "grid": {"lo_hz": GRID_LO_HZ, "hi_hz": GRID_HI_HZ, "points": GRID_POINTS},
        "check_indices": CHECK_INDICES,
        "check_w_rad_s": ws,
        "mimo": mimo,
        "specs": specs,
    });
    let text = serde_json::to_string_pretty(&doc).expect("JSON");
    std::fs::write(path, text).unwrap_or_else(|e| panic!("writing {path}: {e}"));
    eprintln!("freqresp bench: reference values written to {path}");
}

fn bench_freqresp(c: &mut Criterion, s: &Setup) {
    let siso = s.cl.transfer(Input::PhiH, Output::TauH);
    c.bench_function("freqresp_10k_siso", |b| {
        b.iter(|| {
            let fr = FrequencyResponse::improper(black_box(&siso));
            let grid = black_box(&s.grid);
            let mut out = vec![Complex64::new(0.0, 0.0); grid.len()];
            fr.siso_many(grid, &mut out);
            black_box(out)
        })
    });
    c.bench_function("freqresp_10k_mimo", |b| {
        b.iter(|| {
            let fr = FrequencyResponse::improper(black_box(&s.cl.sys));
            let grid = black_box(&s.grid);
            let pm = fr.outputs() * fr.inputs();
            let mut out = vec![Complex64::new(0.0, 0.0); grid.len() * pm];
            fr.at_many(grid, &mut out);
            black_box(out)
        })
    });
    // The per-point API (one `siso(w)` / `at(w)` call per frequency, `at` returning a
    // `DMatrix` each time), for comparison with the batch calls above.
    c.bench_function("freqresp_10k_siso_per_point", |b| {
        b.iter(|| {
            let fr = FrequencyResponse::improper(black_box(&siso));
            let out: Vec<Complex64> = black_box(&s.grid).iter().map(|&w| fr.siso(w)).collect();
            black_box(out)
        })
    });
    c.bench_function("freqresp_10k_mimo_per_point", |b| {
        b.iter(|| {
            let fr = FrequencyResponse::improper(black_box(&s.cl.sys));
            let out: Vec<_> = black_box(&s.grid).iter().map(|&w| fr.at(w)).collect();
            black_box(out)
        })
    });
}

fn bench_peaks(c: &mut Criterion, s: &Setup) {
    let opts = PeakOptions::default();
    for (kind, band, sys) in spec_systems(s) {
        c.bench_function(&format!("peak_{}", kind.name()), |b| {
            b.iter(|| band_peak_improper(black_box(&sys), black_box(band), &opts).unwrap())
        });
    }
}

fn bench_analyze(c: &mut Criterion, s: &Setup) {
    let opts = AnalysisOptions::default();
    c.bench_function("analyze_full", |b| {
        b.iter(|| {
            analyze(
                black_box(&s.plant),
                &s.controller,
                s.controller.zd_ratio,
                &s.req,
                &opts,
            )
            .unwrap()
        })
    });
}

fn main() {
    let s = setup();
    if let Some(path) = std::env::var_os("SEA_FREQRESP_REFERENCE") {
        write_reference(&s, &path.to_string_lossy());
    }
    // Small sample counts: the whole bench takes about a minute on a 2-core VM.
    let mut c = Criterion::default()
        .sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .configure_from_args();
    bench_freqresp(&mut c, &s);
    bench_peaks(&mut c, &s);
    let mut c = c
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(8));
    bench_analyze(&mut c, &s);
    c.final_summary();
}
