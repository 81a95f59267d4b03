//! The trade-off made visible: designs along error against command noise against
//! command peak, each tuned against the same baseline with other shares of its figures
//! ([`crate::baseline`]), drawn as an SVG scatter with the baseline and any marked
//! design (the shipped one) on the same axes.
//!
//! Each point is a full synthesis (`tune`, eq. 7's weighted error minimized under the
//! requirements with `gamma_2` at `command_peak_share` of the baseline's command peak and
//! the command noise at `noise_share` of its); the chain is warm-started point to point,
//! since local optima decide these margins.

use std::fmt::Write as _;
use std::path::Path;

use crate::baseline::{BaselineError, apply};
use crate::controller::Controller;
use crate::plant::SeaPlant;
use crate::requirements::{Requirements, SpecKind};
use crate::tune::{TuneError, TuneOptions, tune};

/// Options of [`front`].
#[derive(Debug, Clone, PartialEq)]
pub struct FrontOptions {
    /// Shares of the baseline's per-cycle command noise, one design each.
    pub noise_shares: Vec<f64>,
    /// Shares of the baseline's command peak, crossed with `noise_shares`.
    pub command_peak_shares: Vec<f64>,
}

impl Default for FrontOptions {
    fn default() -> Self {
        Self {
            noise_shares: vec![0.6, 0.8, 1.0],
            command_peak_shares: vec![0.93, 1.0],
        }
    }
}

/// Why a front cannot be computed.
#[derive(Debug, thiserror::Error)]
pub enum FrontError {
    /// The requirements name no baseline.
    #[error("the front needs a baseline (the rig profile's default, or --baseline FILE)")]
    NoBaseline,
    /// The baseline.
    #[error(transparent)]
    Baseline(#[from] BaselineError),
    /// A synthesis.
    #[error(transparent)]
    Tune(#[from] TuneError),
}

/// One design of the front, or a marked controller.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontPoint {
    /// Label.
    pub label: String,
    /// Every hard requirement met.
    pub feasible: bool,
    /// Unweighted error peak on `[0, w_e]`, Nm/rad.
    pub error_peak: f64,
    /// Per-cycle command noise through the sampled loop, rad/s RMS.
    pub du_rms_rad_s: f64,
    /// `max |T_phi_u|` on `[0, w_u]`, rad/s per rad.
    pub command_peak: f64,
}

/// Tunes one design per pair of shares, chained by warm starts (the first from
/// `opts.warm_starts`). Returns the designs (with their controllers) and the baseline's
/// own point.
pub fn front(
    plant: &SeaPlant,
    req: &Requirements,
    opts: &TuneOptions,
    fo: &FrontOptions,
) -> Result<(Vec<(FrontPoint, Controller)>, FrontPoint), FrontError> {
    let spec = req.baseline.clone().ok_or(FrontError::NoBaseline)?;
    let zd = opts.zd_ratio;
    let mut points = Vec::new();
    let mut base_point = None;
    let mut warm = opts.warm_starts.clone();
    for &c in &fo.command_peak_shares {
        for &n in &fo.noise_shares {
            let mut r = req.clone();
            let mut s = spec.clone();
            s.command_peak_share = c;
            s.noise_share = n;
            r.baseline = Some(s);
            let fig = apply(plant, &mut r, zd, opts.rate_hz)?.ok_or(FrontError::NoBaseline)?;
            base_point.get_or_insert_with(|| FrontPoint {
                label: fig.name.clone(),
                feasible: true,
                error_peak: fig.error_peak,
                du_rms_rad_s: fig.du_rms_rad_s,
                command_peak: fig.command_peak,
            });
            let o = TuneOptions {
                warm_starts: warm.clone(),
                ..opts.clone()
            };
            let t = tune(plant, &r, &o, &|_| {})?;
            if t.feasible {
                warm = vec![t.theta.clone()];
            }
            let mut p = point_of(&t.analysis);
            p.label = format!("u {c:.2}, noise {n:.2}");
            p.feasible = t.feasible;
            points.push((p, t.controller));
        }
    }
    let base = base_point.ok_or(FrontError::NoBaseline)?;
    Ok((points, base))
}

/// A controller's point from its analysis (with a rate, for the noise).
pub fn point_of(a: &crate::analysis::Analysis) -> FrontPoint {
    FrontPoint {
        label: a.controller.clone(),
        feasible: a.ok,
        error_peak: a.error_peak_unweighted,
        du_rms_rad_s: a
            .command_noise
            .as_ref()
            .and_then(|c| c.noise)
            .map_or(f64::NAN, |n| n.du_rms_rad_s),
        command_peak: a
            .specs
            .iter()
            .find(|s| s.name == SpecKind::U)
            .map_or(f64::NAN, |s| s.peak),
    }
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The front as SVG: error peak against command noise, each design a circle labelled
/// with its shares and command peak; `marks` (the baseline, a shipped design) as
/// squares.
pub fn front_svg(title: &str, designs: &[FrontPoint], marks: &[FrontPoint]) -> String {
    let (w, h, ml, mr, mt, mb) = (760.0, 480.0, 80.0, 220.0, 50.0, 60.0);
    let all: Vec<&FrontPoint> = designs
        .iter()
        .chain(marks)
        .filter(|p| p.error_peak.is_finite() && p.du_rms_rad_s.is_finite())
        .collect();
    let span = |f: &dyn Fn(&FrontPoint) -> f64| {
        let lo = all.iter().map(|p| f(p)).fold(f64::INFINITY, f64::min);
        let hi = all.iter().map(|p| f(p)).fold(f64::NEG_INFINITY, f64::max);
        if !(lo.is_finite() && hi.is_finite()) {
            return (0.0, 1.0);
        }
        let pad = ((hi - lo) * 0.1).max(hi.abs() * 0.02).max(1e-12);
        (lo - pad, hi + pad)
    };
    let (x0, x1) = span(&|p| p.du_rms_rad_s);
    let (y0, y1) = span(&|p| p.error_peak);
    let px = |x: f64| ml + (x - x0) / (x1 - x0) * (w - ml - mr);
    let py = |y: f64| h - mb - (y - y0) / (y1 - y0) * (h - mt - mb);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="24" font-size="14" text-anchor="middle">{}</text>"#,
        w / 2.0,
        esc(title)
    );
    let _ = writeln!(
        s,
        r#"<rect x="{ml}" y="{mt}" width="{}" height="{}" fill="none" stroke="black"/>"#,
        w - ml - mr,
        h - mt - mb
    );
    for i in 0..=4 {
        let fx = x0 + (x1 - x0) * i as f64 / 4.0;
        let fy = y0 + (y1 - y0) * i as f64 / 4.0;
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{}" text-anchor="middle">{fx:.3}</text>"#,
            px(fx),
            h - mb + 16.0
        );
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{:.1}" text-anchor="end">{fy:.5}</text>"#,
            ml - 6.0,
            py(fy) + 4.0
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">command noise, RMS change of omega_d per cycle (rad/s)</text>"#,
        ml + (w - ml - mr) / 2.0,
        h - 18.0
    );
    let _ = writeln!(
        s,
        r#"<text x="18" y="{}" text-anchor="middle" transform="rotate(-90 18 {})">unweighted error peak, 0-6 Hz (Nm/rad)</text>"#,
        mt + (h - mt - mb) / 2.0,
        mt + (h - mt - mb) / 2.0
    );
    let mut legend_y = mt + 10.0;
    for p in designs {
        if !(p.error_peak.is_finite() && p.du_rms_rad_s.is_finite()) {
            continue;
        }
        let (x, y) = (px(p.du_rms_rad_s), py(p.error_peak));
        let fill = if p.feasible { "#1f77b4" } else { "none" };
        let _ = writeln!(
            s,
            r##"<circle cx="{x:.1}" cy="{y:.1}" r="5" fill="{fill}" stroke="#1f77b4"><title>{}</title></circle>"##,
            esc(&p.label)
        );
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" font-size="10">{:.1}</text>"#,
            x + 7.0,
            y - 4.0,
            p.command_peak
        );
    }
    for (i, p) in marks.iter().enumerate() {
        if !(p.error_peak.is_finite() && p.du_rms_rad_s.is_finite()) {
            continue;
        }
        let colour = ["#d62728", "#2ca02c", "#9467bd"][i % 3];
        let (x, y) = (px(p.du_rms_rad_s), py(p.error_peak));
        let _ = writeln!(
            s,
            r#"<rect x="{:.1}" y="{:.1}" width="10" height="10" fill="{colour}"><title>{}</title></rect>"#,
            x - 5.0,
            y - 5.0,
            esc(&p.label)
        );
        let _ = writeln!(
            s,
            r#"<rect x="{}" y="{:.1}" width="10" height="10" fill="{colour}"/><text x="{}" y="{:.1}">{} ({:.1})</text>"#,
            w - mr + 12.0,
            legend_y,
            w - mr + 28.0,
            legend_y + 9.0,
            esc(&p.label.chars().take(26).collect::<String>()),
            p.command_peak
        );
        legend_y += 18.0;
    }
    let _ = writeln!(
        s,
        r##"<circle cx="{}" cy="{:.1}" r="5" fill="#1f77b4"/><text x="{}" y="{:.1}">designs (open: infeasible);</text><text x="{}" y="{:.1}">numbers: command peak</text><text x="{}" y="{:.1}">max |T_phi_u|, rad/s per rad</text>"##,
        w - mr + 17.0,
        legend_y + 4.0,
        w - mr + 28.0,
        legend_y + 9.0,
        w - mr + 28.0,
        legend_y + 24.0,
        w - mr + 28.0,
        legend_y + 39.0
    );
    s.push_str("</svg>\n");
    s
}

/// Writes [`front_svg`] to `path` (its folder created).
pub fn write_front_svg(
    path: &Path,
    title: &str,
    designs: &[FrontPoint],
    marks: &[FrontPoint],
) -> std::io::Result<()> {
    if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d)?;
    }
    std::fs::write(path, front_svg(title, designs, marks))
}
