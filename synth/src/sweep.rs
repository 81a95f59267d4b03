//! `sea-synth sweep`: the smallest achievable error across desired stiffnesses.
//!
//! The first stiffness is tuned with the usual seeded starts; each next one with a warm
//! start from the previous result, [`WARM_RANDOM_STARTS`] random starts and
//! [`WARM_HOPS`] hops, so the sweep follows a family of controllers.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::plant::SeaPlant;
use crate::requirements::{PAPER_GAMMA_1, Requirements};
use crate::tune::{TuneError, TuneOptions, tune};

/// Random starts per stiffness once the previous stiffness gives a warm start.
pub const WARM_RANDOM_STARTS: usize = 2;

/// Basin hops per stiffness once the previous stiffness gives a warm start.
pub const WARM_HOPS: usize = 2;

/// One stiffness of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepRow {
    /// `Zd / Ks`.
    pub zd_ratio: f64,
    /// Every hard requirement met.
    pub feasible: bool,
    /// The weighted error peak reached (the smallest achievable gamma_1 found).
    pub gamma_e: f64,
    /// `max |T_{phi_h e}|` over `[0, w_e]`, Nm/rad.
    pub error_unweighted: f64,
    /// Sampled-loop passivity deficit, N s/m.
    pub b_def_n_s_per_m: f64,
    /// The controller file written.
    pub file: PathBuf,
    /// Wall time of this stiffness, s.
    pub seconds: f64,
}

/// Errors of a sweep.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// A stiffness could not be tuned at all.
    #[error("at Zd = {0} Ks: {1}")]
    Tune(f64, TuneError),
    /// An output could not be written.
    #[error("writing {0}: {1}")]
    Io(PathBuf, std::io::Error),
    /// The plot could not be drawn.
    #[error("drawing {0}: {1}")]
    Plot(PathBuf, String),
}

/// Parses `START:END:STEP` (inclusive of END within rounding) into stiffness ratios.
pub fn parse_range(s: &str) -> Result<Vec<f64>, String> {
    let parts: Vec<&str> = s.split(':').collect();
    let num = |t: &str| {
        t.trim()
            .parse::<f64>()
            .map_err(|_| format!("`{t}` is not a number"))
    };
    let (a, b, step) = match parts.as_slice() {
        [a] => (num(a)?, num(a)?, 1.0),
        [a, b, st] => (num(a)?, num(b)?, num(st)?),
        _ => return Err("give START:END:STEP, e.g. 0:1:0.05".into()),
    };
    if !(a >= 0.0 && b >= a && step > 0.0 && a.is_finite() && b.is_finite()) {
        return Err("need 0 <= START <= END and STEP > 0".into());
    }
    let n = ((b - a) / step + 1e-9).floor() as usize;
    if n > 1000 {
        return Err(format!("{} stiffnesses is too many", n + 1));
    }
    Ok((0..=n)
        .map(|i| ((a + i as f64 * step) * 1e9).round() / 1e9)
        .collect())
}

/// Tunes each `(zd, requirements)` in order, writing `zd-X.XX.toml` into `out_dir`,
/// then `sweep.csv`, `sweep.md` and `sweep.svg`. `report` is called after each.
pub fn sweep(
    plant: &SeaPlant,
    cases: &[(f64, Requirements)],
    base: &TuneOptions,
    out_dir: &Path,
    report: &dyn Fn(&SweepRow),
) -> Result<Vec<SweepRow>, SweepError> {
    let io = |p: &Path, e: std::io::Error| SweepError::Io(p.to_path_buf(), e);
    std::fs::create_dir_all(out_dir).map_err(|e| io(out_dir, e))?;
    let mut rows = Vec::new();
    let mut warm: Option<Vec<f64>> = None;
    for (zd, req) in cases {
        // With a neighbour to start from, a few random starts and hops besides it
        // suffice, one result is polished, and the filtered-PID continuation is not
        // needed.
        let opts = match &warm {
            Some(theta) => TuneOptions {
                zd_ratio: *zd,
                warm_starts: vec![theta.clone()],
                starts: base.starts.min(WARM_RANDOM_STARTS),
                hops: base.hops.min(WARM_HOPS),
                polish: base.polish.min(1),
                pidf_warm_start: false,
                ..base.clone()
            },
            None => TuneOptions {
                zd_ratio: *zd,
                ..base.clone()
            },
        };
        let r = tune(plant, req, &opts, &|_| {}).map_err(|e| SweepError::Tune(*zd, e))?;
        let file = out_dir.join(format!("zd-{zd:.2}.toml"));
        std::fs::write(&file, r.controller.to_toml()).map_err(|e| io(&file, e))?;
        if r.feasible {
            warm = Some(r.theta.clone());
        }
        let row = SweepRow {
            zd_ratio: *zd,
            feasible: r.feasible,
            gamma_e: r.gamma_e,
            error_unweighted: r.analysis.error_peak_unweighted,
            b_def_n_s_per_m: r
                .analysis
                .sampled
                .as_ref()
                .map_or(f64::NAN, |s| s.b_def_n_s_per_m),
            file,
            seconds: r.elapsed.as_secs_f64(),
        };
        report(&row);
        rows.push(row);
    }
    let csv = out_dir.join("sweep.csv");
    std::fs::write(&csv, table_csv(&rows)).map_err(|e| io(&csv, e))?;
    let md = out_dir.join("sweep.md");
    std::fs::write(&md, table_markdown(&rows)).map_err(|e| io(&md, e))?;
    let svg = out_dir.join("sweep.svg");
    std::fs::write(
        &svg,
        plot_svg(&rows).map_err(|e| SweepError::Plot(svg.clone(), e))?,
    )
    .map_err(|e| io(&svg, e))?;
    Ok(rows)
}

/// The rows as CSV with a header naming units.
pub fn table_csv(rows: &[SweepRow]) -> String {
    let mut s = String::from(
        "zd_ratio,feasible,gamma_e,error_unweighted_nm_per_rad,b_def_n_s_per_m,seconds\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{:.6e},{:.6e},{:.4},{:.3}",
            r.zd_ratio, r.feasible, r.gamma_e, r.error_unweighted, r.b_def_n_s_per_m, r.seconds
        );
    }
    s
}

/// The rows as a Markdown table.
pub fn table_markdown(rows: &[SweepRow]) -> String {
    let mut s = String::from(
        "| Zd/Ks | feasible | gamma_1 reached | unweighted error peak (Nm/rad) | b_def (N s/m) | time (s) |\n|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "| {:.2} | {} | {:.5} | {:.5} | {:.3} | {:.2} |",
            r.zd_ratio,
            if r.feasible { "yes" } else { "**no**" },
            r.gamma_e,
            r.error_unweighted,
            r.b_def_n_s_per_m,
            r.seconds
        );
    }
    s
}

/// gamma_1 reached and the unweighted error against Zd, with the paper's gamma_1.
pub fn plot_svg(rows: &[SweepRow]) -> Result<String, String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (800, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let ymax = rows
            .iter()
            .flat_map(|r| [r.gamma_e, r.error_unweighted])
            .chain(PAPER_GAMMA_1.iter().map(|p| p.1))
            .filter(|v| v.is_finite())
            .fold(0.0, f64::max)
            * 1.1;
        let xmax = rows.iter().map(|r| r.zd_ratio).fold(1.0, f64::max);
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Smallest error reached vs desired stiffness",
                ("sans-serif", 22),
            )
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..xmax, 0.0..ymax.max(1e-6))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("Zd / Ks")
            .y_desc("peak gain")
            .draw()
            .map_err(|e| e.to_string())?;
        let series = |f: fn(&SweepRow) -> f64| -> Vec<(f64, f64)> {
            rows.iter()
                .map(|r| (r.zd_ratio, f(r)))
                .filter(|p| p.1.is_finite())
                .collect()
        };
        let g = series(|r| r.gamma_e);
        let e = series(|r| r.error_unweighted);
        chart
            .draw_series(LineSeries::new(g.clone(), BLUE.stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label("gamma_1 reached: max |W_e T_phi->e| on [0, 6 Hz]")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        chart
            .draw_series(g.iter().map(|p| Circle::new(*p, 3, BLUE.filled())))
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(LineSeries::new(e.clone(), RED.stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label("unweighted error peak max |T_phi->e|, Nm/rad")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(2)));
        chart
            .draw_series(e.iter().map(|p| Circle::new(*p, 3, RED.filled())))
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(
                PAPER_GAMMA_1
                    .iter()
                    .map(|p| TriangleMarker::new(*p, 7, BLACK.filled())),
            )
            .map_err(|e| e.to_string())?
            .label("paper's gamma_1 (hand-tuned)")
            .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, BLACK.filled()));
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.9))
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges() {
        assert_eq!(parse_range("0:1:0.05").unwrap().len(), 21);
        assert_eq!(parse_range("0:1:0.05").unwrap()[20], 1.0);
        assert_eq!(parse_range("0.6").unwrap(), vec![0.6]);
        assert!(parse_range("1:0:0.1").is_err());
        assert!(parse_range("0:1").is_err());
        assert!(parse_range("0:1:x").unwrap_err().contains("`x`"));
    }
}
