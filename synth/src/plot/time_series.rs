//! The time-domain figure of recorded runs, as the paper draws its Figs. 6, 7 and 10:
//! four panels sharing the time axis, (a) the hand's motion `phi_h`, (b) the
//! interaction torque `tau_h` over the desired torque `tau_d`, (c) the error
//! `e = tau_d - tau_h` and (d) the controller's output `omega_d` with dashed lines at
//! its saturation `+-omega_max`. Several runs are drawn side by side, one column of
//! four panels each, titled by the run's name, on the same time and value axes per
//! row so that they compare at a glance.
//!
//! Long runs are decimated for drawing by min and max per pixel column
//! ([`min_max_decimate`]): a 10 s run at 1 kHz makes a small SVG and a one-sample
//! peak still shows.

use std::io;
use std::ops::Range;
use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{
    AXIS_DESC_PX, Area, CURVE, DESIRED, DrawResult, FONT, LABEL_PX, LegendKey, LegendRow, VIOLATED,
    draw_legend, px, render, sig, text_size,
};
use crate::plant::SeaPlant;
use crate::recording::Recording;

/// Size of one run's column of four panels, pixels; `n` runs make a figure `n` columns
/// wide (plus the figure's title, when given).
pub const COLUMN_SIZE: (u32, u32) = (800, 1000);

/// Height of the figure's title, pixels.
const FIGURE_TITLE_PX: u32 = 24;
/// Height of a run's title above its column, pixels.
const RUN_TITLE_PX: u32 = 21;
/// Height of a panel's caption, pixels.
const PANEL_TITLE_PX: u32 = 17;
/// Colour of the desired torque `tau_d`, drawn wide under `tau_h`.
const TAU_D: RGBColor = DESIRED;

/// How the figure is drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct TimeSeriesOptions {
    /// Title above all columns; none: only the runs' names.
    pub title: Option<String>,
    /// The saturation of `omega_d` drawn in (d), rad/s (the plant's `omega_max_rad_s`).
    pub omega_max_rad_s: f64,
}

impl Default for TimeSeriesOptions {
    /// No title; the paper's plant's saturation, 44 rad/s.
    fn default() -> Self {
        Self {
            title: None,
            omega_max_rad_s: SeaPlant::default().omega_max_rad_s,
        }
    }
}

/// The four panels of a column, top to bottom.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Panel {
    /// (a) the hand's motion `phi_h`, rad.
    PhiH,
    /// (b) `tau_h` and `tau_d` overlaid, Nm.
    Torque,
    /// (c) the error `e = tau_d - tau_h`, Nm.
    Error,
    /// (d) `omega_d` and its saturation, rad/s.
    OmegaD,
}

impl Panel {
    /// The panels, top to bottom.
    pub const ALL: [Panel; 4] = [Panel::PhiH, Panel::Torque, Panel::Error, Panel::OmegaD];

    /// The panel's caption.
    pub fn title(self) -> &'static str {
        match self {
            Panel::PhiH => "(a) Hand motion phi_h",
            Panel::Torque => "(b) Interaction torque tau_h over desired torque tau_d",
            Panel::Error => "(c) Torque error e = tau_d - tau_h",
            Panel::OmegaD => "(d) Desired motor velocity omega_d",
        }
    }

    /// The label of the panel's value axis, with its unit.
    pub fn y_desc(self) -> &'static str {
        match self {
            Panel::PhiH => "phi_h (rad)",
            Panel::Torque => "torque (Nm)",
            Panel::Error => "e (Nm)",
            Panel::OmegaD => "omega_d (rad/s)",
        }
    }

    /// The series drawn in the panel.
    fn series(self, r: &Recording) -> Vec<&[f64]> {
        match self {
            Panel::PhiH => vec![&r.phi_h],
            Panel::Torque => vec![&r.tau_d, &r.tau_h],
            Panel::Error => vec![&r.e],
            Panel::OmegaD => vec![&r.omega_d],
        }
    }
}

/// The label of the shared time axis.
pub const TIME_DESC: &str = "Time (s)";

/// How (d) labels its lines at `+-omega_max`: `saturation +44 rad/s`.
pub const SATURATION: &str = "saturation";

/// What (d)'s legend adds when `omega_d` reached the saturation.
pub const SATURATED: &str = ", saturated";

/// The figure of `runs` as SVG text: one column of the four [`Panel`]s per run.
pub fn time_series_svg(runs: &[Recording], opts: &TimeSeriesOptions) -> io::Result<String> {
    if runs.is_empty() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "no recording to draw: give at least one",
        ));
    }
    let (w, h) = COLUMN_SIZE;
    let width = w * runs.len() as u32;
    let title = opts.title.as_deref().map(|t| Title::wrap(t, width));
    let extra = title.as_ref().map_or(0, Title::height_px);
    render("the time-domain figure", (width, h + extra), |root| {
        draw(root, runs, title.as_ref(), opts)
    })
}

/// Writes the figure of `runs` to `path` (its folder created if missing).
pub fn write_time_series(
    path: &Path,
    runs: &[Recording],
    opts: &TimeSeriesOptions,
) -> io::Result<()> {
    let svg = time_series_svg(runs, opts)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(path, svg)
}

/// The figure's title in lines that fit its width: one line at [`FIGURE_TITLE_PX`]
/// when it fits, else smaller and broken between words (a scenario's description is
/// often longer than a column is wide).
#[derive(Debug, Clone, PartialEq)]
struct Title {
    lines: Vec<String>,
    px: u32,
}

impl Title {
    /// Font size of a title that needs more than one line, pixels.
    const WRAPPED_PX: u32 = 16;

    fn wrap(text: &str, width_px: u32) -> Self {
        let one_line = Self::lines(text, width_px, FIGURE_TITLE_PX);
        if one_line.len() <= 1 {
            return Self {
                lines: one_line,
                px: FIGURE_TITLE_PX,
            };
        }
        Self {
            lines: Self::lines(text, width_px, Self::WRAPPED_PX),
            px: Self::WRAPPED_PX,
        }
    }

    /// Greedy word wrap at an average advance of 0.6 em per character (sans-serif
    /// averages about 0.55 em: a little room to spare).
    fn lines(text: &str, width_px: u32, px: u32) -> Vec<String> {
        let max_chars = ((f64::from(width_px) - 20.0) / (0.6 * f64::from(px))).max(10.0) as usize;
        let mut lines = Vec::new();
        let mut line = String::new();
        for word in text.split_whitespace() {
            let len = line.chars().count();
            if len > 0 && len + 1 + word.chars().count() > max_chars {
                lines.push(std::mem::take(&mut line));
            }
            if !line.is_empty() {
                line.push(' ');
            }
            line.push_str(word);
        }
        if !line.is_empty() {
            lines.push(line);
        }
        lines
    }

    fn line_px(&self) -> u32 {
        self.px * 5 / 4
    }

    /// Height of the title's band above the columns, pixels.
    fn height_px(&self) -> u32 {
        self.line_px() * self.lines.len() as u32 + 16
    }

    /// Draws the lines centred in the band at the top of `root`; returns the area below.
    fn draw<'a>(&self, root: &Area<'a>) -> Result<Area<'a>, DrawingAreaErrorKind<io::Error>> {
        let (band, rest) = root.split_vertically(self.height_px());
        let centre = band.dim_in_pixel().0 as i32 / 2;
        let style =
            TextStyle::from((FONT, self.px).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
        for (i, line) in self.lines.iter().enumerate() {
            let y = 6 + (i as u32 * self.line_px()) as i32;
            band.draw(&Text::new(line.as_str(), (centre, y), style.clone()))?;
        }
        Ok(rest)
    }
}

fn draw(
    root: &Area,
    runs: &[Recording],
    title: Option<&Title>,
    opts: &TimeSeriesOptions,
) -> DrawResult {
    let root = match title {
        Some(t) => t.draw(root)?,
        None => root.clone(),
    };
    let t = time_range(runs);
    let ranges: Vec<Range<f64>> = Panel::ALL
        .iter()
        .map(|&p| value_range(p, runs, opts.omega_max_rad_s))
        .collect();
    for (col, run) in root.split_evenly((1, runs.len())).iter().zip(runs) {
        let col = col.titled(&run.name, (FONT, fitted_px(col, &run.name, RUN_TITLE_PX)))?;
        for ((area, &panel), y) in col
            .split_evenly((4, 1))
            .iter()
            .zip(&Panel::ALL)
            .zip(&ranges)
        {
            draw_panel(area, panel, run, &t, y, opts)?;
        }
    }
    Ok(())
}

/// The largest font size up to `max_px` at which `text` fits the width of `area`
/// (a run's name is one word); never below 8 px, where a long name is cut rather than
/// made unreadable.
fn fitted_px(area: &Area, text: &str, max_px: u32) -> u32 {
    let width = area.dim_in_pixel().0 as i32 - 10;
    (8..=max_px)
        .rev()
        .find(|&px| text_size(area, text, px).0 <= width)
        .unwrap_or(8)
}

/// The time span of all runs: the shared time axis.
fn time_range(runs: &[Recording]) -> Range<f64> {
    let (lo, hi) = finite_bounds(runs.iter().map(|r| r.t_s.as_slice()));
    match (lo, hi) {
        (lo, hi) if lo < hi => lo..hi,
        (lo, _) if lo.is_finite() => lo - 0.5..lo + 0.5,
        _ => 0.0..1.0,
    }
}

/// The value axis of `panel`, shared by all runs: their finite values (and in (d) the
/// saturation lines), padded, with headroom at the top for the legend.
fn value_range(panel: Panel, runs: &[Recording], omega_max: f64) -> Range<f64> {
    let (mut lo, mut hi) = finite_bounds(runs.iter().flat_map(|r| panel.series(r)));
    if panel == Panel::OmegaD && omega_max.is_finite() && omega_max > 0.0 {
        lo = lo.min(-omega_max);
        hi = hi.max(omega_max);
    }
    if lo > hi {
        return -1.0..1.0;
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(lo.abs()).max(1e-300) {
        let d = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        (lo, hi) = (lo - d, hi + d);
    }
    let span = hi - lo;
    // (d)'s legend must clear the upper saturation line and its label.
    let headroom = if panel == Panel::OmegaD { 0.4 } else { 0.3 };
    (lo - 0.06 * span)..(hi + headroom * span)
}

fn finite_bounds<'a>(series: impl Iterator<Item = &'a [f64]>) -> (f64, f64) {
    series
        .flatten()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        })
}

/// Decimals of tick labels on an axis spanning `span`: enough for the step `plotters`
/// picks, about a tenth of the span.
fn decimals(span: f64) -> usize {
    if !(span.is_finite() && span > 0.0) {
        return 1;
    }
    (1.0 - span.log10().floor()).clamp(0.0, 8.0) as usize
}

/// A tick label with `d` decimals; a tick at zero computed as -1e-17 prints as 0.
fn tick(v: f64, d: usize) -> String {
    let v = if v.abs() < 0.5 * 10f64.powi(-(d as i32)) {
        0.0
    } else {
        v
    };
    format!("{v:.d$}")
}

/// The points of `(t, y)` to draw in `columns` pixel columns over `t_range`: in each
/// column the smallest and the largest value, in the order they occur, so that the
/// line covers every sample's value (peaks stay) with at most two points per column.
/// Samples with a non-finite time or value break the line; samples outside `t_range`
/// are left out. Returns the polylines (each of one point or more), in time order.
/// Series of fewer samples than columns come back whole.
pub fn min_max_decimate(
    t: &[f64],
    y: &[f64],
    t_range: &Range<f64>,
    columns: usize,
) -> Vec<Vec<(f64, f64)>> {
    let columns = columns.max(1);
    let span = t_range.end - t_range.start;
    let column = |t: f64| {
        if span > 0.0 {
            (((t - t_range.start) / span * columns as f64).floor() as usize).min(columns - 1)
        } else {
            0
        }
    };
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut line: Vec<(f64, f64)> = Vec::new();
    let mut cur: Option<Bucket> = None;
    for (&ti, &yi) in t.iter().zip(y) {
        if !(ti.is_finite() && yi.is_finite()) {
            if let Some(b) = cur.take() {
                b.push_to(&mut line);
            }
            if !line.is_empty() {
                out.push(std::mem::take(&mut line));
            }
            continue;
        }
        if ti < t_range.start || ti > t_range.end {
            continue;
        }
        let c = column(ti);
        let p = (ti, yi);
        match &mut cur {
            Some(b) if b.column == c => {
                if yi < b.lo.1 {
                    b.lo = p;
                }
                if yi > b.hi.1 {
                    b.hi = p;
                }
            }
            _ => {
                if let Some(b) = cur.replace(Bucket {
                    column: c,
                    lo: p,
                    hi: p,
                }) {
                    b.push_to(&mut line);
                }
            }
        }
    }
    if let Some(b) = cur {
        b.push_to(&mut line);
    }
    if !line.is_empty() {
        out.push(line);
    }
    out
}

/// One pixel column of [`min_max_decimate`]: its smallest and largest points.
struct Bucket {
    column: usize,
    lo: (f64, f64),
    hi: (f64, f64),
}

impl Bucket {
    /// Appends the column's points to `line`, in time order.
    fn push_to(self, line: &mut Vec<(f64, f64)>) {
        if self.lo == self.hi {
            line.push(self.lo);
        } else if self.lo.0 <= self.hi.0 {
            line.extend([self.lo, self.hi]);
        } else {
            line.extend([self.hi, self.lo]);
        }
    }
}

/// How far, pixels, a drawn polyline may pass from a point it leaves out.
const SIMPLIFY_PX: f64 = 0.5;

/// The polyline `points` (pixels) with the points left out that lie within `eps`
/// pixels of the line through their kept neighbours (Ramer-Douglas-Peucker): the
/// drawing is the same to the pixel, peaks and corners stay, straight and gently
/// curving runs shrink to a few points. The first and last points are kept.
pub fn simplify(points: &[(i32, i32)], eps: f64) -> Vec<(i32, i32)> {
    if points.len() < 3 {
        return points.to_vec();
    }
    let mut keep = vec![false; points.len()];
    keep[0] = true;
    keep[points.len() - 1] = true;
    let mut stack = vec![(0, points.len() - 1)];
    while let Some((a, b)) = stack.pop() {
        if b <= a + 1 {
            continue;
        }
        let (p, q) = (points[a], points[b]);
        let (dx, dy) = (f64::from(q.0 - p.0), f64::from(q.1 - p.1));
        let len = dx.hypot(dy);
        let dist = |r: (i32, i32)| {
            let (rx, ry) = (f64::from(r.0 - p.0), f64::from(r.1 - p.1));
            if len == 0.0 {
                rx.hypot(ry)
            } else {
                (rx * dy - ry * dx).abs() / len
            }
        };
        let (far, d) = (a + 1..b)
            .map(|i| (i, dist(points[i])))
            .fold((a, -1.0), |m, x| if x.1 > m.1 { x } else { m });
        if d > eps {
            keep[far] = true;
            stack.push((a, far));
            stack.push((far, b));
        }
    }
    points
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|(p, _)| *p)
        .collect()
}

type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// One panel of one run.
fn draw_panel(
    area: &Area,
    panel: Panel,
    run: &Recording,
    t: &Range<f64>,
    y: &Range<f64>,
    opts: &TimeSeriesOptions,
) -> DrawResult {
    let bottom = panel == Panel::OmegaD;
    let mut ch = ChartBuilder::on(area)
        .margin(6)
        .margin_right(24)
        .caption(panel.title(), (FONT, PANEL_TITLE_PX))
        .x_label_area_size(if bottom { 46 } else { 24 })
        .y_label_area_size(76)
        .build_cartesian_2d(t.clone(), y.clone())?;
    let (xd, yd) = (decimals(t.end - t.start), decimals(y.end - y.start));
    let x_fmt = move |v: &f64| tick(*v, xd);
    let y_fmt = move |v: &f64| tick(*v, yd);
    let mut mesh = ch.configure_mesh();
    mesh.x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .x_labels(11)
        .y_labels(6)
        .y_max_light_lines(1)
        .x_max_light_lines(1)
        .y_desc(panel.y_desc())
        .axis_desc_style((FONT, AXIS_DESC_PX))
        .label_style((FONT, LABEL_PX))
        .bold_line_style(BLACK.mix(0.18))
        .light_line_style(BLACK.mix(0.06));
    if bottom {
        mesh.x_desc(TIME_DESC);
    }
    mesh.draw()?;

    let plot = ch.plotting_area().strip_coord_spec();
    let columns = plot.dim_in_pixel().0 as usize;
    let mut obstacles = Vec::new();
    let mut legend = Vec::new();
    match panel {
        Panel::PhiH => {
            curve(
                &ch,
                &plot,
                run,
                &run.phi_h,
                t,
                columns,
                CURVE.stroke_width(1),
                &mut obstacles,
            )?;
        }
        Panel::Torque => {
            // tau_d wide and light under tau_h: where they coincide both still show.
            let wide = TAU_D.mix(0.6).stroke_width(4);
            let thin = CURVE.stroke_width(1);
            curve(
                &ch,
                &plot,
                run,
                &run.tau_d,
                t,
                columns,
                wide,
                &mut obstacles,
            )?;
            curve(
                &ch,
                &plot,
                run,
                &run.tau_h,
                t,
                columns,
                thin,
                &mut obstacles,
            )?;
            legend.push(LegendRow {
                label: "tau_h (actual)".into(),
                key: LegendKey::Line(CURVE.stroke_width(2)),
            });
            legend.push(LegendRow {
                label: "tau_d (desired)".into(),
                key: LegendKey::Line(wide),
            });
        }
        Panel::Error => {
            curve(
                &ch,
                &plot,
                run,
                &run.e,
                t,
                columns,
                CURVE.stroke_width(1),
                &mut obstacles,
            )?;
            legend.push(LegendRow {
                label: format!("e, max |e| = {} Nm", sig(run.max_abs_e(), 3)),
                key: LegendKey::Line(CURVE.stroke_width(2)),
            });
        }
        Panel::OmegaD => {
            let w = opts.omega_max_rad_s;
            let base = plot.get_base_pixel();
            if w.is_finite() && w > 0.0 {
                // Each line labelled at its left end, just above it (the legend keeps
                // to one row, so it fits above the upper line).
                let style = TextStyle::from((FONT, LABEL_PX).into_font())
                    .color(&VIOLATED)
                    .pos(Pos::new(HPos::Left, VPos::Bottom));
                for lim in [w, -w] {
                    ch.draw_series(DashedLineSeries::new(
                        [(t.start, lim), (t.end, lim)],
                        10,
                        6,
                        VIOLATED.stroke_width(2),
                    ))?;
                    let n = 60;
                    for i in 0..=n {
                        let ti = t.start + (t.end - t.start) * i as f64 / n as f64;
                        obstacles.push(px(&ch, base, (ti, lim)));
                    }
                    let sign = if lim > 0.0 { '+' } else { '-' };
                    let label = format!("{SATURATION} {sign}{w} rad/s");
                    let (x, y) = px(&ch, base, (t.start, lim));
                    let (x, y) = (x + 8, y - 4);
                    let (tw, th) = text_size(&plot, &label, LABEL_PX);
                    plot.draw(&Text::new(label, (x, y), style.clone()))?;
                    for p in [(x, y), (x + tw, y), (x, y - th), (x + tw, y - th)] {
                        obstacles.extend(std::iter::repeat_n(p, 50));
                    }
                }
            }
            curve(
                &ch,
                &plot,
                run,
                &run.omega_d,
                t,
                columns,
                CURVE.stroke_width(1),
                &mut obstacles,
            )?;
            let max = run.max_abs_omega_d();
            let saturated = if w.is_finite() && w > 0.0 && max >= w {
                SATURATED
            } else {
                ""
            };
            legend.push(LegendRow {
                label: format!("omega_d, max |omega_d| = {} rad/s{saturated}", sig(max, 3)),
                key: LegendKey::Line(CURVE.stroke_width(2)),
            });
        }
    }
    if legend.is_empty() {
        Ok(())
    } else {
        draw_legend(&plot, &legend, &obstacles)
    }
}

/// Draws `values` of `run` over its time, decimated to `columns`, as polylines in
/// pixel space (consecutive equal pixels merged); adds the pixels to `obstacles`.
#[allow(clippy::too_many_arguments)]
fn curve(
    ch: &Chart,
    plot: &Area,
    run: &Recording,
    values: &[f64],
    t: &Range<f64>,
    columns: usize,
    style: ShapeStyle,
    obstacles: &mut Vec<(i32, i32)>,
) -> DrawResult {
    let base = plot.get_base_pixel();
    for line in min_max_decimate(&run.t_s, values, t, columns) {
        let mut pixels: Vec<(i32, i32)> = line.iter().map(|&p| px(ch, base, p)).collect();
        pixels.dedup();
        let pixels = simplify(&pixels, SIMPLIFY_PX);
        obstacles.extend(&pixels);
        if pixels.len() == 1 {
            plot.draw(&Circle::new(pixels[0], 1, style.filled()))?;
        } else {
            plot.draw(&PathElement::new(pixels, style))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run of `n` samples at 1 kHz: a chirp-like motion, tau_d = 0.6 phi_h, a small
    /// error with a one-sample spike at `spike`, omega_d proportional to the motion's
    /// rate.
    fn run(name: &str, n: usize, spike: usize) -> Recording {
        let mut r = Recording {
            name: name.into(),
            ..Recording::default()
        };
        for i in 0..n {
            let t = i as f64 * 1e-3;
            let phi = (std::f64::consts::TAU * (0.5 + t) * t).sin();
            let e = if i == spike {
                0.02
            } else {
                0.001 * (40.0 * t).sin()
            };
            r.t_s.push(t);
            r.phi_h.push(phi);
            r.tau_d.push(0.6 * phi);
            r.tau_h.push(0.6 * phi - e);
            r.e.push(e);
            r.omega_d.push(10.0 * (std::f64::consts::TAU * t).cos());
        }
        r
    }

    fn esc(s: &str) -> String {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
            .replace('\'', "&apos;")
    }

    #[test]
    fn decimation_keeps_min_and_max_of_every_column_in_time_order() {
        let t: Vec<f64> = (0..1000).map(|i| i as f64).collect();
        let mut y: Vec<f64> = t.iter().map(|t| (t / 50.0).sin()).collect();
        y[537] = 9.0; // a one-sample peak
        y[538] = -9.0;
        let r = 0.0..999.0;
        let lines = min_max_decimate(&t, &y, &r, 100);
        assert_eq!(lines.len(), 1);
        let pts = &lines[0];
        assert!(pts.len() <= 200 && pts.len() >= 100, "{}", pts.len());
        assert!(pts.windows(2).all(|w| w[0].0 < w[1].0), "time order");
        assert!(pts.contains(&(537.0, 9.0)) && pts.contains(&(538.0, -9.0)));
        // Every column's extremes are kept: the envelope equals the data's.
        for c in 0..100 {
            let in_col = |x: f64| ((x / 999.0 * 100.0).floor() as usize).min(99) == c;
            let data: Vec<f64> = t
                .iter()
                .zip(&y)
                .filter(|(x, _)| in_col(**x))
                .map(|p| *p.1)
                .collect();
            let kept: Vec<f64> = pts.iter().filter(|p| in_col(p.0)).map(|p| p.1).collect();
            let max = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
            assert_eq!(max(&kept), max(&data), "column {c}");
            assert_eq!(min(&kept), min(&data), "column {c}");
        }
    }

    #[test]
    fn decimation_breaks_at_non_finite_values_and_keeps_short_series() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0];
        let y = [1.0, 2.0, f64::NAN, 4.0, 5.0];
        let lines = min_max_decimate(&t, &y, &(0.0..4.0), 1000);
        assert_eq!(
            lines,
            vec![vec![(0.0, 1.0), (1.0, 2.0)], vec![(3.0, 4.0), (4.0, 5.0)]]
        );
        // Outside the range: left out.
        let lines = min_max_decimate(&t, &[1.0; 5], &(1.0..3.0), 1000);
        assert_eq!(lines, vec![vec![(1.0, 1.0), (2.0, 1.0), (3.0, 1.0)]]);
        assert!(min_max_decimate(&[], &[], &(0.0..1.0), 10).is_empty());
    }

    #[test]
    fn figure_has_four_titled_panels_per_run_side_by_side() {
        let runs = [run("paper-hinf-0.6", 600, 300), run("pid-0.6", 400, 100)];
        let opts = TimeSeriesOptions {
            title: Some("Zd = 0.6 Ks <chirp>".into()),
            ..TimeSeriesOptions::default()
        };
        let svg = time_series_svg(&runs, &opts).unwrap();
        let (w, h) = COLUMN_SIZE;
        let doc = roxmltree::Document::parse(&svg).expect("well-formed XML");
        assert_eq!(doc.root_element().tag_name().name(), "svg");
        // One line of title at full size: its band is one line plus the margins.
        assert!(svg.contains(&format!(
            "width=\"{}\" height=\"{}\"",
            2 * w,
            h + FIGURE_TITLE_PX * 5 / 4 + 16
        )));
        assert!(svg.contains(&esc("Zd = 0.6 Ks <chirp>")));
        for name in ["paper-hinf-0.6", "pid-0.6"] {
            assert_eq!(svg.matches(&format!(">\n{name}\n<")).count(), 1, "{name}");
        }
        // Whole text elements, so `e (Nm)` does not match within `torque (Nm)`.
        let text = |s: &str| svg.matches(&format!(">\n{}\n</text>", esc(s))).count();
        for p in Panel::ALL {
            assert_eq!(text(p.title()), 2, "{p:?}");
            assert_eq!(text(p.y_desc()), 2, "{p:?}");
        }
        assert_eq!(text(TIME_DESC), 2);
        // Legends with the runs' own figures; the spike is the max.
        assert!(svg.contains("e, max |e| = 0.0200 Nm"), "legend of (c)");
        assert_eq!(text("saturation +44 rad/s"), 2, "upper saturation line");
        assert_eq!(text("saturation -44 rad/s"), 2, "lower saturation line");
        assert_eq!(
            text("omega_d, max |omega_d| = 10.0 rad/s"),
            2,
            "not saturated"
        );
        assert!(svg.contains("tau_d (desired)") && svg.contains("tau_h (actual)"));
    }

    #[test]
    fn a_long_title_is_broken_between_words_into_lines_that_fit() {
        let short = Title::wrap("Zd = 0.6 Ks", 800);
        assert_eq!((short.lines.len(), short.px), (1, FIGURE_TITLE_PX));
        let words: Vec<String> = (0..60).map(|i| format!("word{i}")).collect();
        let text = words.join(" ");
        let long = Title::wrap(&text, 800);
        assert_eq!(long.px, Title::WRAPPED_PX);
        assert!(long.lines.len() > 1);
        // Every word once, in order, and no line wider than the column at 0.6 em.
        assert_eq!(long.lines.join(" "), text);
        let max_chars = (780.0 / (0.6 * f64::from(Title::WRAPPED_PX))) as usize;
        assert!(long.lines.iter().all(|l| l.chars().count() <= max_chars));
        // Drawn: each line is its own text element, and the figure grows by the band.
        let opts = TimeSeriesOptions {
            title: Some(text.clone()),
            ..TimeSeriesOptions::default()
        };
        let svg = time_series_svg(&[run("r", 300, 100)], &opts).unwrap();
        for line in &long.lines {
            assert_eq!(svg.matches(&format!(">\n{line}\n<")).count(), 1, "{line}");
        }
        let (_, h) = COLUMN_SIZE;
        assert!(svg.contains(&format!("height=\"{}\"", h + long.height_px())));
    }

    #[test]
    fn saturation_lines_follow_the_option_and_say_when_reached() {
        let mut r = run("sat", 300, 1000);
        r.omega_d[150] = 30.0;
        let opts = TimeSeriesOptions {
            title: None,
            omega_max_rad_s: 25.0,
        };
        let svg = time_series_svg(&[r], &opts).unwrap();
        assert!(
            svg.contains(">\nsaturation +25 rad/s\n<")
                && svg.contains(">\nsaturation -25 rad/s\n<")
        );
        assert!(svg.contains("max |omega_d| = 30.0 rad/s, saturated"));
        assert!(svg.contains(&format!("height=\"{}\"", COLUMN_SIZE.1)));
        // Dashed lines are short polylines in the saturation colour.
        let red = format!(
            "stroke=\"#{:02X}{:02X}{:02X}\"",
            VIOLATED.0, VIOLATED.1, VIOLATED.2
        );
        assert!(svg.matches(&red).count() > 10, "dashes");
    }

    #[test]
    fn a_long_run_makes_a_small_svg_that_keeps_its_peak() {
        // 10 s at 1 kHz.
        let r = run("long", 10_000, 7_777);
        let svg = time_series_svg(&[r], &TimeSeriesOptions::default()).unwrap();
        assert!(svg.len() < 60_000, "{} bytes", svg.len());
        assert!(svg.contains("max |e| = 0.0200 Nm"));
        // No polyline has more points than about two per pixel column.
        for line in svg.lines().filter(|l| l.starts_with("<polyline")) {
            let n = line.split("points=\"").nth(1).unwrap().split(' ').count();
            assert!(n <= 2 * COLUMN_SIZE.0 as usize, "{n} points");
        }
    }

    #[test]
    fn no_runs_is_an_error_and_degenerate_data_still_draws() {
        let err = time_series_svg(&[], &TimeSeriesOptions::default()).unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
        // One sample, constant values, NaNs: an axis of some width, no NaN in the SVG.
        let r = Recording {
            name: "one".into(),
            t_s: vec![1.0, 2.0],
            phi_h: vec![0.5, f64::NAN],
            tau_h: vec![0.0, 0.0],
            tau_d: vec![0.0, 0.0],
            e: vec![f64::NAN, f64::NAN],
            omega_d: vec![3.0, 3.0],
        };
        let svg = time_series_svg(&[r], &TimeSeriesOptions::default()).unwrap();
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
        assert_eq!(value_range(Panel::Error, &[], 44.0), -1.0..1.0);
        let y = value_range(Panel::Torque, &[run("x", 1, 5)], 44.0);
        assert!(y.start < 0.0 && y.end > 0.0, "{y:?}");
    }

    #[test]
    fn simplify_keeps_what_shows_and_drops_what_does_not() {
        // A straight run, a one-pixel spike, a corner.
        let mut pts: Vec<(i32, i32)> = (0..50).map(|x| (x, 10)).collect();
        pts.push((50, 30));
        pts.extend((51..100).map(|x| (x, 10)));
        pts.extend((1..40).map(|y| (99, 10 + y)));
        let s = simplify(&pts, 0.5);
        assert_eq!(
            s,
            vec![(0, 10), (49, 10), (50, 30), (51, 10), (99, 10), (99, 49)]
        );
        // Every point left out lies within 0.5 px of the polyline kept.
        let circle: Vec<(i32, i32)> = (0..400)
            .map(|i| {
                let a = f64::from(i) / 400.0 * std::f64::consts::TAU;
                (
                    (300.0 * a.cos()).round() as i32,
                    (80.0 * a.sin()).round() as i32,
                )
            })
            .collect();
        let s = simplify(&circle, 0.5);
        assert!(
            s.len() < circle.len() / 2,
            "{} of {}",
            s.len(),
            circle.len()
        );
        let seg_dist = |r: (i32, i32), p: (i32, i32), q: (i32, i32)| {
            let (px, py, qx, qy, rx, ry) = (
                f64::from(p.0),
                f64::from(p.1),
                f64::from(q.0),
                f64::from(q.1),
                f64::from(r.0),
                f64::from(r.1),
            );
            let (dx, dy) = (qx - px, qy - py);
            let t = (((rx - px) * dx + (ry - py) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
            (rx - px - t * dx).hypot(ry - py - t * dy)
        };
        for &r in &circle {
            let d = s
                .windows(2)
                .map(|w| seg_dist(r, w[0], w[1]))
                .fold(f64::INFINITY, f64::min);
            assert!(d <= 0.5 + 1e-9, "{r:?} is {d} px off");
        }
        assert_eq!(simplify(&[(1, 1), (2, 2)], 0.5), [(1, 1), (2, 2)]);
    }

    #[test]
    fn tick_labels() {
        assert_eq!(decimals(0.02), 3);
        assert_eq!(decimals(2.0), 1);
        assert_eq!(decimals(100.0), 0);
        assert_eq!(tick(-1e-17, 3), "0.000");
        assert_eq!(tick(0.005, 3), "0.005");
    }
}
