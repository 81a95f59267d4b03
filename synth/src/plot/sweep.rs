//! The figure of `sea-synth sweep`: the smallest weighted error (gamma_1) and the
//! unweighted error peak reached against the desired stiffness, with the paper's
//! hand-tuned gamma_1.

use std::io;
use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::{Area, DrawResult, render, write};
use crate::requirements::PAPER_GAMMA_1;

/// File name of the figure.
pub const SWEEP_FILE: &str = "sweep.svg";

/// Size of the figure, pixels.
const SIZE: (u32, u32) = (800, 500);

/// One stiffness of the figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepPoint {
    /// `Zd / Ks`.
    pub zd_ratio: f64,
    /// The weighted error peak reached (gamma_1).
    pub gamma_e: f64,
    /// `max |T_{phi_h e}|` over `[0, w_e]`, Nm/rad.
    pub error_unweighted: f64,
}

/// Writes the figure of `points` as [`SWEEP_FILE`] into `dir` (which must exist),
/// returning the file written.
pub fn write_sweep(dir: &Path, points: &[SweepPoint]) -> io::Result<PathBuf> {
    write(dir, SWEEP_FILE, &sweep_svg(points)?)
}

/// The figure of `points` as SVG text.
pub fn sweep_svg(points: &[SweepPoint]) -> io::Result<String> {
    render("the sweep", SIZE, |root| draw(root, points))
}

fn draw(root: &Area, points: &[SweepPoint]) -> DrawResult {
    let ymax = points
        .iter()
        .flat_map(|p| [p.gamma_e, p.error_unweighted])
        .chain(PAPER_GAMMA_1.iter().map(|p| p.1))
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        * 1.1;
    let xmax = points.iter().map(|p| p.zd_ratio).fold(1.0, f64::max);
    let mut chart = ChartBuilder::on(root)
        .caption(
            "Smallest error reached vs desired stiffness",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..xmax, 0.0..ymax.max(1e-6))?;
    chart
        .configure_mesh()
        .x_desc("Zd / Ks")
        .y_desc("peak gain")
        .draw()?;
    let series = |f: fn(&SweepPoint) -> f64| -> Vec<(f64, f64)> {
        points
            .iter()
            .map(|p| (p.zd_ratio, f(p)))
            .filter(|p| p.1.is_finite())
            .collect()
    };
    let g = series(|p| p.gamma_e);
    let e = series(|p| p.error_unweighted);
    chart
        .draw_series(LineSeries::new(g.clone(), BLUE.stroke_width(2)))?
        .label("gamma_1 reached: max |W_e T_phi->e| on [0, 6 Hz]")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    chart.draw_series(g.iter().map(|p| Circle::new(*p, 3, BLUE.filled())))?;
    chart
        .draw_series(LineSeries::new(e.clone(), RED.stroke_width(2)))?
        .label("unweighted error peak max |T_phi->e|, Nm/rad")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(2)));
    chart.draw_series(e.iter().map(|p| Circle::new(*p, 3, RED.filled())))?;
    chart
        .draw_series(
            PAPER_GAMMA_1
                .iter()
                .map(|p| TriangleMarker::new(*p, 7, BLACK.filled())),
        )?
        .label("paper's gamma_1 (hand-tuned)")
        .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, BLACK.filled()));
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE.mix(0.9))
        .draw()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figure_has_both_curves_the_paper_marks_and_skips_non_finite_values() {
        let points = [
            SweepPoint {
                zd_ratio: 0.0,
                gamma_e: 0.05,
                error_unweighted: 0.02,
            },
            SweepPoint {
                zd_ratio: 0.5,
                gamma_e: f64::INFINITY,
                error_unweighted: 0.01,
            },
            SweepPoint {
                zd_ratio: 1.0,
                gamma_e: 0.004,
                error_unweighted: 0.001,
            },
        ];
        let svg = sweep_svg(&points).unwrap();
        assert!(svg.starts_with("<svg"), "{}", &svg[..svg.len().min(80)]);
        assert!(svg.contains("Smallest error reached vs desired stiffness"));
        assert!(svg.contains("paper&apos;s gamma_1") || svg.contains("paper's gamma_1"));
        // Points drawn as circles: 2 finite gamma_1 values + 3 error values, plus none
        // from the legend (the legend draws lines and a triangle).
        assert_eq!(svg.matches("<circle").count(), 5, "{svg}");
        let dir = std::env::temp_dir().join(format!("sea-plot-sweep-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = write_sweep(&dir, &points).unwrap();
        assert_eq!(f, dir.join(SWEEP_FILE));
        assert_eq!(std::fs::read_to_string(&f).unwrap(), svg);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
