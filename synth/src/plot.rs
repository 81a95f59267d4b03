//! SVG plots of the paper's Fig. 5: the closed-loop frequency responses of the
//! requirements (a)-(e) with their bounds, and the Bode plot of the rendered
//! impedance (f); in [`sweep`], the figure of a sweep over stiffnesses; and in
//! [`time_series`], the time-domain figures of recorded runs (the paper's Figs. 6, 7
//! and 10).
//!
//! SVG only, no PNG: `plotters`' bitmap backend draws text only through a font
//! rasterizer, either `ttf` (system fonts found through `font-kit`) or `ab_glyph`
//! with a TrueType file shipped in the binary. Neither is cheap, so convert the SVG
//! instead, e.g. `rsvg-convert -o fig5.png fig5.svg`. The SVG backend writes text as
//! `<text>` elements and needs no fonts; label sizes are estimated from the
//! character count, as `plotters` does without a font backend.

use std::io;
use std::ops::Range;
use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::coord::ranged1d::{
    AsRangedCoord, DefaultFormatting, KeyPointHint, KeyPointWeight, ValueFormatter,
};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::analysis::{Analysis, Fig5Curves, SpecResult};
use crate::requirements::SpecKind;

pub mod sweep;
pub mod time_series;

/// File names of the panels (a)-(f), in order.
pub const PANEL_FILES: [&str; 6] = [
    "fig5a-weighted-error.svg",
    "fig5b-control.svg",
    "fig5c-disturbance.svg",
    "fig5d-noise.svg",
    "fig5e-passivity.svg",
    "fig5f-impedance.svg",
];

/// File name of the figure with all six panels in a 3 x 2 grid.
pub const GRID_FILE: &str = "fig5.svg";

/// Size of one panel, pixels; the grid figure is 2 x 3 of these.
pub const PANEL_SIZE: (u32, u32) = (800, 600);

/// Colour of a bound that is met.
const MET: RGBColor = RGBColor(0, 140, 0);
/// Colour of a bound that is violated.
const VIOLATED: RGBColor = RGBColor(200, 0, 0);
/// Colour of the achieved response.
const CURVE: RGBColor = RGBColor(31, 100, 180);
/// Colour of the desired impedance in (f).
const DESIRED: RGBColor = RGBColor(230, 120, 0);
/// Fill of the band where a bound applies (drawn at [`BAND_ALPHA`]).
const BAND: RGBColor = RGBColor(255, 190, 60);
/// Opacity of the band shading: light, so the grid and curves stay visible.
const BAND_ALPHA: f64 = 0.18;

/// Widest magnitude range shown, dB: deeper notches are cut off at the bottom so the
/// region around the bound keeps its resolution.
const MAX_SPAN_DB: f64 = 120.0;

const FONT: &str = "sans-serif";
const TITLE_PX: u32 = 21;
const AXIS_DESC_PX: u32 = 16;
const LABEL_PX: u32 = 14;

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;
type DrawResult = Result<(), DrawingAreaErrorKind<io::Error>>;
type LogChart<'a, 'b, Y> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<LogCoord<f64>, Y>>;

/// Writes the six panels of Fig. 5 into `dir` (created if missing) as one SVG each
/// ([`PANEL_FILES`]) and all six in one grid ([`GRID_FILE`]), returning the files
/// written, the grid last.
pub fn write_fig5(dir: &Path, curves: &Fig5Curves, a: &Analysis) -> io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let x = FreqAxis::new(&curves.f_hz);
    let panels = panels(curves, a);
    let mut written = Vec::with_capacity(PANEL_FILES.len() + 1);
    for (file, panel) in PANEL_FILES.iter().zip(&panels) {
        let svg = render("Fig. 5", PANEL_SIZE, |root| panel.draw(root, &x, curves, a))?;
        written.push(write(dir, file, &svg)?);
    }
    let (w, h) = PANEL_SIZE;
    let svg = render("Fig. 5", (2 * w, 3 * h), |root| {
        for (area, panel) in root.split_evenly((3, 2)).iter().zip(&panels) {
            panel.draw(area, &x, curves, a)?;
        }
        Ok(())
    })?;
    written.push(write(dir, GRID_FILE, &svg)?);
    Ok(written)
}

fn write(dir: &Path, file: &str, svg: &str) -> io::Result<PathBuf> {
    let path = dir.join(file);
    std::fs::write(&path, svg)?;
    Ok(path)
}

/// Draws `what` into an in-memory SVG, so that file errors come from `std::fs` with
/// their own message rather than through `plotters`.
fn render(
    what: &str,
    size: (u32, u32),
    draw: impl FnOnce(&Area) -> DrawResult,
) -> io::Result<String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE)
            .and_then(|()| draw(&root))
            .and_then(|()| root.present())
            .map_err(|e| io::Error::other(format!("drawing {what}: {e}")))?;
    }
    Ok(svg)
}

/// One panel of the figure.
enum Panel<'a> {
    /// (a)-(e): a gain against its bound.
    Magnitude(MagPanel<'a>),
    /// (f): the Bode plot of the impedance.
    Impedance,
}

impl Panel<'_> {
    fn draw(&self, area: &Area, x: &FreqAxis, curves: &Fig5Curves, a: &Analysis) -> DrawResult {
        match self {
            Panel::Magnitude(p) => draw_magnitude_panel(area, x, p),
            Panel::Impedance => draw_impedance_panel(area, x, curves, a),
        }
    }
}

/// What [`draw_magnitude_panel`] needs: a title, the gain, and the requirement on it.
struct MagPanel<'a> {
    title: String,
    curve_label: String,
    values: &'a [f64],
    spec: Option<&'a SpecResult>,
    /// How the bound is named in the legend (`gamma_1`, ...).
    bound_name: &'static str,
    /// Smallest magnitude range shown, dB.
    min_span_db: f64,
}

fn panels<'a>(curves: &'a Fig5Curves, a: &'a Analysis) -> Vec<Panel<'a>> {
    let mag = |letter: char, what: &str, kind: SpecKind, values: &'a [f64], bound_name| {
        let curve_label = match kind {
            SpecKind::Passivity => format!("|{}|", kind.transfer()),
            _ => format!("|T| {}", kind.transfer()),
        };
        Panel::Magnitude(MagPanel {
            title: format!(
                "({letter}) {what}: {}, eq. ({})",
                kind.transfer(),
                kind.equation()
            ),
            curve_label,
            values,
            spec: a.specs.iter().find(|s| s.name == kind),
            bound_name,
            // `|S|` of a near-lossless impedance stays within a fraction of a dB of
            // the bound: zoom in so the margin (or the excess) is visible.
            min_span_db: if kind == SpecKind::Passivity {
                0.5
            } else {
                20.0
            },
        })
    };
    vec![
        mag(
            'a',
            "Weighted error",
            SpecKind::E,
            &curves.weighted_error,
            "gamma_1",
        ),
        mag(
            'b',
            "Control effort",
            SpecKind::U,
            &curves.control,
            "gamma_2",
        ),
        mag(
            'c',
            "Disturbance",
            SpecKind::D,
            &curves.disturbance,
            "gamma_3",
        ),
        mag('d', "Noise", SpecKind::N, &curves.noise, "gamma_5"),
        mag(
            'e',
            "Passivity",
            SpecKind::Passivity,
            &curves.scattering,
            "bound",
        ),
        Panel::Impedance,
    ]
}

/// The logarithmic frequency axis shared by all panels: the range of `f_hz`.
struct FreqAxis<'a> {
    /// The grid of the curves, Hz.
    f_hz: &'a [f64],
    range: Range<f64>,
    /// Whether each grid point is usable on a log axis (positive and finite).
    valid: Vec<bool>,
}

impl<'a> FreqAxis<'a> {
    fn new(f_hz: &'a [f64]) -> Self {
        let valid: Vec<bool> = f_hz.iter().map(|f| f.is_finite() && *f > 0.0).collect();
        let (mut lo, mut hi) = (f64::INFINITY, 0.0_f64);
        for (&f, _) in f_hz.iter().zip(&valid).filter(|(_, v)| **v) {
            lo = lo.min(f);
            hi = hi.max(f);
        }
        // Nothing (or one point) to span: fall back to the paper's decades.
        let range = if lo < hi { lo..hi } else { 0.01..1000.0 };
        Self { f_hz, range, valid }
    }

    fn clamp(&self, f: f64) -> f64 {
        f.clamp(self.range.start, self.range.end)
    }
}

fn db(v: f64) -> f64 {
    20.0 * v.log10()
}

/// `v` with `digits` significant digits, in plain notation where that stays short.
fn sig(v: f64, digits: usize) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if v == 0.0 {
        return "0".to_string();
    }
    let e = v.abs().log10().floor() as i32;
    if (-3..5).contains(&e) {
        format!("{:.*}", (digits as i32 - 1 - e).max(0) as usize, v)
    } else {
        format!("{v:.*e}", digits.saturating_sub(1))
    }
}

/// Decimals of a dB value on an axis spanning `span` dB: enough for the tick step
/// `plotters` picks, about a tenth of the span.
fn db_decimals(span: f64) -> usize {
    (1.0 - span.log10().floor()).clamp(0.0, 3.0) as usize
}

/// Tick label of the log frequency axis: `0.01`, `1`, `1000` rather than `1e-2`.
fn fmt_hz_tick(f: &f64) -> String {
    let decimals = (-f.log10().floor()).max(0.0) as usize;
    format!("{f:.decimals$}")
}

/// The polylines of a curve: points with a usable frequency and a value inside `y`
/// (non-finite values and notches below the axis break the line instead of pulling
/// it off the plot), also broken at jumps larger than `max_jump` (phase wrapping).
fn segments(x: &FreqAxis, y: &[f64], y_range: &Range<f64>, max_jump: f64) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    for ((&f, &v), &ok) in x.f_hz.iter().zip(y).zip(&x.valid) {
        let inside = ok && v.is_finite() && v >= y_range.start && v <= y_range.end;
        let jump = cur
            .last()
            .is_some_and(|&(_, last)| (v - last).abs() > max_jump);
        if !inside || jump {
            if cur.len() > 1 {
                out.push(std::mem::take(&mut cur));
            }
            cur.clear();
        }
        if inside {
            cur.push((f, v));
        }
    }
    if cur.len() > 1 {
        out.push(cur);
    }
    out
}

/// A magnitude axis in dB covering the finite `values` and the `marks` (bound, peak),
/// at least `min_span` wide, rounded out to whole steps (10 dB for wide spans), with
/// headroom at the top for the legend.
fn db_range(values: impl Iterator<Item = f64>, marks: &[f64], min_span: f64) -> Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values
        .chain(marks.iter().copied())
        .filter(|v| v.is_finite())
    {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return -60.0..20.0;
    }
    lo = lo.max(hi - MAX_SPAN_DB);
    if hi - lo < min_span {
        let mid = 0.5 * (lo + hi);
        (lo, hi) = (mid - 0.5 * min_span, mid + 0.5 * min_span);
    }
    let span = hi - lo;
    let step = 10f64.powf((span / 2.0).log10().floor()).min(10.0);
    let lo = ((lo - 0.05 * span) / step).floor() * step;
    let hi = ((hi + 0.3 * span) / step).ceil() * step;
    lo..hi
}

/// A rectangle in pixels, relative to the plotting area.
#[derive(Debug, Clone, Copy)]
struct Rect {
    x0: i32,
    y0: i32,
    x1: i32,
    y1: i32,
}

impl Rect {
    fn sized(x0: i32, y0: i32, (w, h): (i32, i32)) -> Self {
        Self {
            x0,
            y0,
            x1: x0 + w,
            y1: y0 + h,
        }
    }

    fn contains(&self, (x, y): (i32, i32)) -> bool {
        (self.x0..=self.x1).contains(&x) && (self.y0..=self.y1).contains(&y)
    }

    fn inside(&self, outer: &Rect) -> bool {
        self.x0 >= outer.x0 && self.y0 >= outer.y0 && self.x1 <= outer.x1 && self.y1 <= outer.y1
    }
}

/// The candidate box covering the fewest `obstacles` (pixels of curves, lines and
/// labels already drawn); candidates not inside `bounds` lose. Ties go to the
/// earlier candidate, so the order states the preference. Should none fit, the
/// first is moved inside `bounds` as far as it goes.
fn least_crowded(candidates: &[Rect], obstacles: &[(i32, i32)], bounds: &Rect) -> Rect {
    let score = |r: &Rect| {
        let hits = obstacles.iter().filter(|&&p| r.contains(p)).count();
        if r.inside(bounds) { hits } else { usize::MAX }
    };
    let r = candidates
        .iter()
        .copied()
        .min_by_key(score)
        .expect("at least one candidate");
    let dx = (bounds.x0 - r.x0).max(0) + (bounds.x1 - r.x1).min(0);
    let dy = (bounds.y0 - r.y0).max(0) + (bounds.y1 - r.y1).min(0);
    Rect {
        x0: r.x0 + dx,
        y0: r.y0 + dy,
        x1: r.x1 + dx,
        y1: r.y1 + dy,
    }
}

/// Approximate box of a text, pixels, with the same estimate `plotters` uses.
fn text_size(area: &Area, text: &str, px: u32) -> (i32, i32) {
    area.estimate_text_size(text, &TextStyle::from((FONT, px).into_font()))
        .map_or((text.len() as i32 * px as i32 / 2, px as i32), |(w, h)| {
            (w as i32, h as i32)
        })
}

/// One legend row: the label and how its key is drawn.
struct LegendRow {
    label: String,
    key: LegendKey,
}

enum LegendKey {
    Line(ShapeStyle),
    Dashed(RGBColor),
    Fill(RGBColor, f64),
}

/// Draws a legend in the corner of the chart's plotting area that covers the fewest
/// `obstacles` (pixels relative to the plotting area).
fn draw_legend(area: &Area, rows: &[LegendRow], obstacles: &[(i32, i32)]) -> DrawResult {
    const KEY_W: i32 = 34;
    const PAD: i32 = 8;
    let line_h = LABEL_PX as i32 + 6;
    let text_w = rows
        .iter()
        .map(|r| text_size(area, &r.label, LABEL_PX).0)
        .max()
        .unwrap_or(0);
    let (w, h) = (
        KEY_W + text_w + 3 * PAD,
        rows.len() as i32 * line_h + 2 * PAD,
    );
    let (aw, ah) = area.dim_in_pixel();
    let (aw, ah) = (aw as i32, ah as i32);
    let m = 6;
    let candidates = [
        Rect::sized(aw - w - m, m, (w, h)),
        Rect::sized(m, m, (w, h)),
        Rect::sized(aw - w - m, ah - h - m, (w, h)),
        Rect::sized(m, ah - h - m, (w, h)),
    ];
    let r = least_crowded(&candidates, obstacles, &Rect::sized(0, 0, (aw, ah)));
    area.draw(&Rectangle::new(
        [(r.x0, r.y0), (r.x1, r.y1)],
        WHITE.mix(0.88).filled(),
    ))?;
    area.draw(&Rectangle::new(
        [(r.x0, r.y0), (r.x1, r.y1)],
        BLACK.mix(0.35),
    ))?;
    let font = (FONT, LABEL_PX).into_font();
    for (i, row) in rows.iter().enumerate() {
        let yc = r.y0 + PAD + i as i32 * line_h + line_h / 2;
        let (k0, k1) = (r.x0 + PAD, r.x0 + PAD + KEY_W);
        match row.key {
            LegendKey::Line(style) => {
                area.draw(&PathElement::new(vec![(k0, yc), (k1, yc)], style))?;
            }
            LegendKey::Dashed(c) => {
                for s in [0, 13, 26] {
                    area.draw(&PathElement::new(
                        vec![(k0 + s, yc), ((k0 + s + 8).min(k1), yc)],
                        c.stroke_width(2),
                    ))?;
                }
            }
            LegendKey::Fill(c, alpha) => {
                // Stronger than in the plot, so the small key reads at a glance.
                area.draw(&Rectangle::new(
                    [(k0, yc - 6), (k1, yc + 6)],
                    c.mix(alpha * 2.0).filled(),
                ))?;
            }
        }
        area.draw(&Text::new(
            row.label.clone(),
            (k1 + PAD, yc),
            TextStyle::from(font.clone()).pos(Pos::new(HPos::Left, VPos::Center)),
        ))?;
    }
    Ok(())
}

fn band_text(s: &SpecResult) -> String {
    match s.band_hz {
        [Some(0.0), None] => "all f".to_string(),
        [Some(lo), None] => format!("f >= {lo} Hz"),
        [Some(0.0), Some(hi)] => format!("f <= {hi} Hz"),
        [Some(lo), Some(hi)] => format!("{lo} <= f <= {hi} Hz"),
        [None, _] => "?".to_string(),
    }
}

fn status_colour(ok: bool) -> RGBColor {
    if ok { MET } else { VIOLATED }
}

/// A chart on `area` with a log frequency axis and the mesh drawn.
fn chart<'a, 'b, Y>(
    area: &'a Area<'b>,
    x: &FreqAxis,
    y: Y,
    y_desc: &str,
    x_desc: Option<&str>,
    caption: Option<&str>,
) -> Result<LogChart<'a, 'b, Y::CoordDescType>, DrawingAreaErrorKind<io::Error>>
where
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let mut b = ChartBuilder::on(area);
    b.margin(12)
        .margin_right(24)
        .x_label_area_size(if x_desc.is_some() { 48 } else { 26 })
        .y_label_area_size(64);
    if let Some(c) = caption {
        b.caption(c, (FONT, TITLE_PX));
    }
    let mut ch = b.build_cartesian_2d(x.range.clone().log_scale(), y)?;
    let r = ch.y_range();
    let decimals = db_decimals(r.end - r.start);
    let y_fmt = move |v: &f64| {
        // A tick at 0 computed as -1e-17 would print as "-0.00".
        let v = if v.abs() < 0.5 * 10f64.powi(-(decimals as i32)) {
            0.0
        } else {
            *v
        };
        format!("{v:.decimals$}")
    };
    let mut mesh = ch.configure_mesh();
    mesh.x_label_formatter(&fmt_hz_tick)
        .y_label_formatter(&y_fmt)
        .y_max_light_lines(1)
        .y_desc(y_desc)
        .axis_desc_style((FONT, AXIS_DESC_PX))
        .label_style((FONT, LABEL_PX))
        .bold_line_style(BLACK.mix(0.18))
        .light_line_style(BLACK.mix(0.06));
    if let Some(d) = x_desc {
        mesh.x_desc(d);
    }
    mesh.draw()?;
    Ok(ch)
}

/// Panels (a)-(e): `|T|` in dB over frequency; where the requirement has a bound,
/// the band where it applies shaded and the bound drawn over it, green if met and
/// red if violated; the achieved peak marked and labelled; a legend.
fn draw_magnitude_panel(area: &Area, x: &FreqAxis, p: &MagPanel) -> DrawResult {
    let f_hz = &x.range;
    let values_db: Vec<f64> = p.values.iter().map(|&v| db(v)).collect();
    let bound = p.spec.and_then(|s| s.bound.map(|b| (s, b)));
    let peak = p
        .spec
        .filter(|s| s.peak.is_finite() && s.peak > 0.0)
        .map(|s| (x.clamp(s.peak_hz.unwrap_or(f64::INFINITY)), db(s.peak)));
    let mut marks = Vec::new();
    marks.extend(bound.map(|(_, b)| db(b)));
    marks.extend(peak.map(|(_, v)| v));
    let visible = values_db
        .iter()
        .zip(&x.valid)
        .filter(|(_, ok)| **ok)
        .map(|(v, _)| *v);
    let y = db_range(visible, &marks, p.min_span_db);

    let mut ch = chart(
        area,
        x,
        y.clone(),
        "|T| (dB)",
        Some("Frequency (Hz)"),
        Some(&p.title),
    )?;
    let plot = ch.plotting_area().strip_coord_spec();
    let base = plot.get_base_pixel();

    let mut legend = Vec::new();
    let mut obstacles = Vec::new();
    if let Some((s, b)) = bound {
        let lo = s.band_hz[0].unwrap_or(0.0).max(f_hz.start);
        let hi = s.band_hz[1].unwrap_or(f64::INFINITY).min(f_hz.end);
        if lo < hi {
            // Shading first, so the curve and the bound lie on top.
            ch.draw_series(std::iter::once(Rectangle::new(
                [(lo, y.start), (hi, y.end)],
                BAND.mix(BAND_ALPHA).filled(),
            )))?;
            let bdb = db(b);
            let colour = status_colour(s.ok);
            if y.contains(&bdb) {
                ch.draw_series(DashedLineSeries::new(
                    [(lo, bdb), (hi, bdb)],
                    12,
                    6,
                    colour.stroke_width(3),
                ))?;
                let n = 60;
                for i in 0..=n {
                    let f = lo * (hi / lo).powf(i as f64 / n as f64);
                    obstacles.push(px(&ch, base, (f, bdb)));
                }
            }
            let verdict = if s.ok { "met" } else { "violated" };
            let name = if s.name == SpecKind::Passivity {
                format!("{} {b}", p.bound_name)
            } else {
                format!("{} = {b}", p.bound_name)
            };
            legend.push(LegendRow {
                label: format!("{name} ({bdb:.1} dB): {verdict}"),
                key: LegendKey::Dashed(colour),
            });
            legend.push(LegendRow {
                label: format!("band {}", band_text(s)),
                key: LegendKey::Fill(BAND, BAND_ALPHA),
            });
        }
    }

    for seg in segments(x, &values_db, &y, f64::INFINITY) {
        obstacles.extend(seg.iter().map(|&pt| px(&ch, base, pt)));
        ch.draw_series(LineSeries::new(seg, CURVE.stroke_width(2)))?;
    }
    legend.insert(
        0,
        LegendRow {
            label: p.curve_label.clone(),
            key: LegendKey::Line(CURVE.stroke_width(2)),
        },
    );

    if let (Some((pf, pdb)), Some(s)) = (peak, p.spec)
        && y.contains(&pdb)
    {
        let at = match s.peak_hz {
            // Off the axis, the marker sits at its edge: say so.
            Some(f) if f < x.range.start || f > x.range.end => {
                format!("{} Hz (off axis)", sig(f, 3))
            }
            Some(f) => format!("{} Hz", sig(f, 3)),
            None => "f -> inf".to_string(),
        };
        // As many digits as the axis resolves, so a peak just over its bound
        // does not read as equal to it.
        let d = db_decimals(y.end - y.start);
        let label = format!("peak {} ({pdb:.*} dB) at {at}", sig(s.peak, 3 + d), d + 1);
        draw_peak(&plot, px(&ch, base, (pf, pdb)), &label, &mut obstacles)?;
    }
    draw_legend(&plot, &legend, &obstacles)
}

/// Marks the achieved peak at pixel `at` (relative to `plot`) with a ring and a
/// label placed where it covers the fewest `obstacles`; adds the label's box to them.
fn draw_peak(
    plot: &Area,
    at: (i32, i32),
    label: &str,
    obstacles: &mut Vec<(i32, i32)>,
) -> DrawResult {
    let (tw, th) = text_size(plot, label, LABEL_PX);
    let size = (tw + 8, th + 6);
    let (w, h) = size;
    let (x, y) = at;
    let g = 10; // gap between the marker and the label
    // Above right, above left, below right, below left of the marker.
    let candidates = [
        Rect::sized(x + g, y - g - h, size),
        Rect::sized(x - g - w, y - g - h, size),
        Rect::sized(x + g, y + g, size),
        Rect::sized(x - g - w, y + g, size),
    ];
    let (aw, ah) = plot.dim_in_pixel();
    let r = least_crowded(
        &candidates,
        obstacles,
        &Rect::sized(0, 0, (aw as i32, ah as i32)),
    );
    plot.draw(&Rectangle::new(
        [(r.x0, r.y0), (r.x1, r.y1)],
        WHITE.mix(0.85).filled(),
    ))?;
    plot.draw(&Circle::new(at, 5, BLACK.stroke_width(2)))?;
    plot.draw(&Circle::new(at, 2, BLACK.filled()))?;
    plot.draw(&Text::new(
        label.to_string(),
        ((r.x0 + r.x1) / 2, (r.y0 + r.y1) / 2),
        TextStyle::from((FONT, LABEL_PX).into_font()).pos(Pos::new(HPos::Center, VPos::Center)),
    ))?;
    // The label's corners and centre and the marker, so the legend keeps clear of
    // them; weighted, as these few points must outweigh a run of curve pixels.
    let c = ((r.x0 + r.x1) / 2, (r.y0 + r.y1) / 2);
    for p in [
        (r.x0, r.y0),
        (r.x1, r.y0),
        (r.x0, r.y1),
        (r.x1, r.y1),
        c,
        at,
    ] {
        obstacles.extend(std::iter::repeat_n(p, 50));
    }
    Ok(())
}

/// Panel (f): the Bode plot of the rendered impedance `Zbar` against the desired
/// `Zbar_d = Zd/s`, magnitude above and phase below, with the passivity limits
/// +-90 deg (the phase form of eq. 6) green if the loop is passive and red if not.
/// One legend, in the magnitude plot, whose falling curves leave a corner free; the
/// phase plot has lines at both +90 and -90 deg and no room for one.
fn draw_impedance_panel(
    area: &Area,
    x: &FreqAxis,
    curves: &Fig5Curves,
    a: &Analysis,
) -> DrawResult {
    let title = format!(
        "(f) Impedance: Zbar vs Zbar_d = Zd/s (Zd = {} Ks), eq. (6)",
        a.zd_ratio
    );
    let area = area.titled(&title, (FONT, TITLE_PX))?;
    let (_, h) = area.dim_in_pixel();
    let (top, bottom) = area.split_vertically(h / 2 - 10);
    let limit = status_colour(a.passive);
    let limit_style = limit.mix(0.55).stroke_width(6);

    // Magnitude.
    let zbar_db: Vec<f64> = curves.zbar_mag.iter().map(|&v| db(v)).collect();
    let zd_db: Vec<f64> = curves.zbar_d_mag.iter().map(|&v| db(v)).collect();
    let visible = zbar_db
        .iter()
        .chain(&zd_db)
        .zip(x.valid.iter().chain(&x.valid))
        .filter(|(_, ok)| **ok)
        .map(|(v, _)| *v);
    let y = db_range(visible, &[], 20.0);
    let mut ch = chart(&top, x, y.clone(), "|Zbar| (dB, Nm s/rad)", None, None)?;
    let plot = ch.plotting_area().strip_coord_spec();
    let base = plot.get_base_pixel();
    let mut obstacles = Vec::new();
    for seg in segments(x, &zd_db, &y, f64::INFINITY) {
        obstacles.extend(seg.iter().map(|&pt| px(&ch, base, pt)));
        ch.draw_series(DashedLineSeries::new(seg, 10, 6, DESIRED.stroke_width(3)))?;
    }
    for seg in segments(x, &zbar_db, &y, f64::INFINITY) {
        obstacles.extend(seg.iter().map(|&pt| px(&ch, base, pt)));
        ch.draw_series(LineSeries::new(seg, CURVE.stroke_width(2)))?;
    }
    let p = &a.passivity;
    let verdict = if a.passive { "passive" } else { "NOT passive" };
    let legend = [
        LegendRow {
            label: format!(
                "actual Zbar: phase in [{:.1}, {:.1}] deg",
                p.phase_min_deg, p.phase_max_deg
            ),
            key: LegendKey::Line(CURVE.stroke_width(2)),
        },
        LegendRow {
            label: format!("desired Zbar_d = {} Ks/s: phase -90 deg", a.zd_ratio),
            key: LegendKey::Dashed(DESIRED),
        },
        LegendRow {
            label: format!("passivity limits +-90 deg: {verdict}"),
            key: LegendKey::Line(limit_style),
        },
    ];
    draw_legend(&plot, &legend, &obstacles)?;

    // Phase.
    let yr = -180.0..180.0;
    let mut ch = chart(
        &bottom,
        x,
        PhaseAxis(yr.clone().into()),
        "Phase (deg)",
        Some("Frequency (Hz)"),
        None,
    )?;
    let (lo, hi) = (x.range.start, x.range.end);
    for lim in [-90.0, 90.0] {
        // Wide and translucent: at -90 deg the limit lies under the desired phase
        // and the low-frequency curve, and must still show.
        ch.draw_series(LineSeries::new([(lo, lim), (hi, lim)], limit_style))?;
    }
    ch.draw_series(DashedLineSeries::new(
        [(lo, -90.0), (hi, -90.0)],
        10,
        6,
        DESIRED.stroke_width(3),
    ))?;
    // Phase wraps at +-180 deg: a jump of more than 180 deg is the wrap, not the curve.
    for seg in segments(x, &curves.zbar_phase_deg, &yr, 180.0) {
        ch.draw_series(LineSeries::new(seg, CURVE.stroke_width(2)))?;
    }
    Ok(())
}

/// Pixel of a data point relative to the plotting area whose corner is `base`.
fn px<X, Y>(
    ch: &ChartContext<SVGBackend, Cartesian2d<X, Y>>,
    base: (i32, i32),
    pt: (X::ValueType, Y::ValueType),
) -> (i32, i32)
where
    X: Ranged,
    Y: Ranged,
{
    let (bx, by) = ch.backend_coord(&pt);
    (bx - base.0, by - base.1)
}

/// The phase axis of (f): the range of `arg`, [-180, 180] deg, ticked every 90 deg
/// so the passivity limits sit on grid lines, light lines every 45 deg. `plotters`'
/// own f64 ticks step by 1, 2 or 5 x 10^k, and its fixed-tick wrapper has no label
/// formatter.
struct PhaseAxis(RangedCoordf64);

impl Ranged for PhaseAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.0.map(value, limit)
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        let step = match hint.weight() {
            KeyPointWeight::Bold => 90,
            KeyPointWeight::Any => 45,
        };
        (-180..=180).step_by(step).map(f64::from).collect()
    }

    fn range(&self) -> Range<f64> {
        self.0.range()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::{AnalysisOptions, analyze, fig5_curves};
    use crate::controller::Controller;
    use crate::plant::SeaPlant;
    use crate::requirements::Requirements;

    const HINF: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../controllers/paper-hinf-0.6.toml"
    );
    const HINF_PID: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../controllers/paper-hinf-pid-0.6.toml"
    );

    /// The analysis and curves of a controller file, as `sea-synth analyze` makes them.
    fn analysed(path: &str) -> (Fig5Curves, Analysis) {
        let k = Controller::from_file(Path::new(path)).unwrap();
        let plant = SeaPlant::default();
        let req = Requirements::paper(k.zd_ratio);
        let a = analyze(&plant, &k, k.zd_ratio, &req, &AnalysisOptions::default()).unwrap();
        let curves = fig5_curves(&plant, &k, k.zd_ratio, &req, 0.01, 1000.0, 800).unwrap();
        (curves, a)
    }

    /// Writes the figure into a fresh temporary directory; returns the SVG texts by
    /// file name, in the order returned.
    fn written(tag: &str, curves: &Fig5Curves, a: &Analysis) -> Vec<(String, String)> {
        let dir = std::env::temp_dir().join(format!("sea-plot-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let files = write_fig5(&dir, curves, a).unwrap();
        let out = files
            .iter()
            .map(|f| {
                assert_eq!(f.parent(), Some(dir.as_path()));
                let name = f.file_name().unwrap().to_string_lossy().into_owned();
                (name, std::fs::read_to_string(f).unwrap())
            })
            .collect();
        std::fs::remove_dir_all(&dir).unwrap();
        out
    }

    /// Text as the SVG backend writes it.
    fn esc(s: &str) -> String {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
            .replace('"', "&quot;")
            .replace('\'', "&apos;")
    }

    fn hex(c: RGBColor) -> String {
        format!("#{:02X}{:02X}{:02X}", c.0, c.1, c.2)
    }

    fn attr<'s>(tag: &'s str, name: &str) -> Option<&'s str> {
        let key = format!(" {name}=\"");
        let i = tag.find(&key)? + key.len();
        tag[i..].split('"').next()
    }

    /// The `<tag .../>` elements of `svg`.
    fn elements<'s>(svg: &'s str, tag: &str) -> Vec<&'s str> {
        let open = format!("<{tag} ");
        svg.match_indices(&open)
            .map(|(i, _)| &svg[i..i + svg[i..].find('>').unwrap()])
            .collect()
    }

    /// Widths of the band shading rectangles.
    fn band_widths(svg: &str) -> Vec<f64> {
        elements(svg, "rect")
            .into_iter()
            .filter(|r| {
                attr(r, "fill") == Some(hex(BAND).as_str())
                    && attr(r, "opacity") == Some(BAND_ALPHA.to_string().as_str())
            })
            .map(|r| attr(r, "width").unwrap().parse().unwrap())
            .collect()
    }

    fn svg_of<'v>(svgs: &'v [(String, String)], name: &str) -> &'v str {
        &svgs.iter().find(|(n, _)| n == name).unwrap().1
    }

    #[test]
    fn plot_writes_seven_svgs_with_titles_axes_bounds_and_peaks() {
        let (curves, a) = analysed(HINF);
        let svgs = written("hinf", &curves, &a);
        let names: Vec<&str> = svgs.iter().map(|(n, _)| n.as_str()).collect();
        let mut expected = PANEL_FILES.to_vec();
        expected.push(GRID_FILE);
        assert_eq!(names, expected);

        let titles = [
            "(a) Weighted error: phi_h -> e~ (W_e e), eq. (7)",
            "(b) Control effort: phi_h -> u, eq. (8)",
            "(c) Disturbance: d -> tau_h, eq. (9)",
            "(d) Noise: n -> tau_h, eq. (11)",
            "(e) Passivity: (Zbar-1)/(Zbar+1), eq. (6)",
            "(f) Impedance: Zbar vs Zbar_d = Zd/s (Zd = 0.6 Ks), eq. (6)",
        ];
        // Bound labels and the achieved peaks of the analysis (table of Section 4.2).
        let marks = [
            &[
                "gamma_1 = 0.016 (-35.9 dB): met",
                "peak 0.00802 (-41.9 dB) at 6.00 Hz",
            ][..],
            &[
                "gamma_2 = 44 (32.9 dB): met",
                "peak 16.7 (24.5 dB) at 6.00 Hz",
            ],
            &[
                "gamma_3 = 0.03 (-30.5 dB): met",
                "peak 0.00281 (-51.0 dB) at 12.1 Hz",
            ],
            &[
                "gamma_5 = 0.3 (-10.5 dB): met",
                "peak 0.268 (-11.4 dB) at 20.0 Hz",
            ],
            &["bound 1 (0.0", "): met", "peak 1.0000", "at 351 Hz"],
            &[
                "passivity limits +-90 deg: passive",
                "phase -90 deg",
                "Phase (deg)",
            ],
        ];
        for (i, ((name, svg), title)) in svgs.iter().zip(titles).enumerate() {
            assert!(svg.starts_with("<svg"), "{name}");
            assert!(svg.trim_end().ends_with("</svg>"), "{name}");
            assert!(svg.contains("width=\"800\" height=\"600\""), "{name}");
            assert!(svg.contains(&esc(title)), "{name}: title {title:?}");
            assert!(svg.contains("Frequency (Hz)"), "{name}");
            let y_label = if i < 5 {
                "|T| (dB)"
            } else {
                "|Zbar| (dB, Nm s/rad)"
            };
            assert!(svg.contains(&esc(y_label)), "{name}");
            for m in marks[i] {
                assert!(svg.contains(&esc(m)), "{name}: {m:?}");
            }
            // Everything met: the bounds are green, nothing is red.
            assert!(svg.contains(&format!("stroke=\"{}\"", hex(MET))), "{name}");
            assert!(!svg.contains(&hex(VIOLATED)), "{name}");
        }

        let grid = svg_of(&svgs, GRID_FILE);
        assert!(grid.starts_with("<svg") && grid.contains("width=\"1600\" height=\"1800\""));
        for t in titles {
            assert!(grid.contains(&esc(t)), "grid: {t:?}");
        }
    }

    #[test]
    fn plot_draws_violated_bounds_red() {
        let (curves, a) = analysed(HINF_PID);
        // The H-infinity PID is not passive and misses gamma_5 (paper Section 4.4).
        assert!(!a.passive);
        let svgs = written("pid", &curves, &a);
        let red = format!("stroke=\"{}\"", hex(VIOLATED));
        let green = format!("stroke=\"{}\"", hex(MET));
        for (name, verdict) in [
            ("fig5d-noise.svg", "gamma_5 = 0.3 (-10.5 dB): violated"),
            ("fig5e-passivity.svg", "): violated"),
            (
                "fig5f-impedance.svg",
                "passivity limits +-90 deg: NOT passive",
            ),
        ] {
            let svg = svg_of(&svgs, name);
            assert!(svg.contains(&red), "{name}");
            assert!(!svg.contains(&green), "{name}");
            assert!(svg.contains(&esc(verdict)), "{name}: {verdict:?}");
        }
        // Shown with enough digits to tell it from the bound: |S| = 1.0025 at 12.7 Hz.
        assert!(svg_of(&svgs, "fig5e-passivity.svg").contains("peak 1.002"));
        for name in ["fig5a-weighted-error.svg", "fig5c-disturbance.svg"] {
            let svg = svg_of(&svgs, name);
            assert!(svg.contains(&green) && !svg.contains(&red), "{name}");
        }
        assert!(svg_of(&svgs, GRID_FILE).contains(&red));
    }

    #[test]
    fn plot_shades_the_band_of_each_bound() {
        let (curves, a) = analysed(HINF);
        let svgs = written("band", &curves, &a);
        let w = |name| {
            let b = band_widths(svg_of(&svgs, name));
            assert_eq!(b.len(), 1, "{name}: {b:?}");
            b[0]
        };
        // (c) applies over all w: the whole plot width, the reference.
        let all = w("fig5c-disturbance.svg");
        assert!(all > 600.0, "{all}");
        assert_eq!(w("fig5e-passivity.svg"), all);
        // On a log axis from 0.01 to 1000 Hz, [0, 6 Hz] and [20 Hz, inf) take these
        // fractions of the width.
        let decades = 5.0;
        for (name, frac) in [
            (
                "fig5a-weighted-error.svg",
                (6.0_f64 / 0.01).log10() / decades,
            ),
            ("fig5b-control.svg", (6.0_f64 / 0.01).log10() / decades),
            ("fig5d-noise.svg", (1000.0_f64 / 20.0).log10() / decades),
        ] {
            let got = w(name) / all;
            assert!((got - frac).abs() < 0.01, "{name}: {got} vs {frac}");
        }
    }

    #[test]
    fn plot_skips_non_finite_values_and_bounds_that_are_off() {
        let (mut curves, mut a) = analysed(HINF);
        curves.f_hz[0] = 0.0; // not on a log axis
        curves.f_hz[1] = f64::NAN;
        for (i, v) in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 0.0, -1.0]
            .into_iter()
            .enumerate()
        {
            curves.weighted_error[100 + i] = v;
            curves.scattering[300 + i] = v;
            curves.zbar_mag[200 + i] = v;
            curves.zbar_phase_deg[400 + i] = v;
        }
        curves.noise = vec![f64::NAN; curves.noise.len()];
        a.specs[1].peak = f64::INFINITY;
        a.specs[2].peak_hz = None;
        let d = a.specs.iter_mut().find(|s| s.name == SpecKind::D).unwrap();
        d.bound = None;

        let svgs = written("nonfinite", &curves, &a);
        assert_eq!(svgs.len(), 7);
        for (name, svg) in &svgs {
            assert!(svg.starts_with("<svg"), "{name}");
            assert!(!svg.contains("NaN") && !svg.contains("inf\""), "{name}");
            // Every line stays on the canvas (an infinite value would map to i32::MAX).
            let (w, h) = if name == GRID_FILE {
                (1600, 1800)
            } else {
                PANEL_SIZE
            };
            for p in elements(svg, "polyline") {
                for xy in attr(p, "points").unwrap().split_whitespace() {
                    let (x, y) = xy.split_once(',').unwrap();
                    let (x, y): (i64, i64) = (x.parse().unwrap(), y.parse().unwrap());
                    assert!(
                        (0..=w as i64).contains(&x) && (0..=h as i64).contains(&y),
                        "{name}: {xy}"
                    );
                }
            }
        }
        // The curves stay strictly inside the plotting area, which the band of an
        // all-w bound ((e)) or its height ((a), a band from the left edge) gives: a
        // NaN drawn would map to the edge.
        for name in ["fig5a-weighted-error.svg", "fig5e-passivity.svg"] {
            let svg = svg_of(&svgs, name);
            let band = elements(svg, "rect")
                .into_iter()
                .find(|r| attr(r, "opacity") == Some(BAND_ALPHA.to_string().as_str()))
                .unwrap();
            let num = |k| attr(band, k).unwrap().parse::<i64>().unwrap();
            let (x0, y0, y1) = (num("x"), num("y"), num("y") + num("height"));
            let curve = format!("stroke=\"{}\"", hex(CURVE));
            let lines: Vec<&str> = elements(svg, "polyline")
                .into_iter()
                .filter(|p| {
                    p.contains(&curve) && attr(p, "points").unwrap().split_whitespace().count() > 2
                })
                .collect();
            // Broken at the bad values: two pieces.
            assert_eq!(lines.len(), 2, "{name}");
            for p in lines {
                for xy in attr(p, "points").unwrap().split_whitespace() {
                    let (x, y) = xy.split_once(',').unwrap();
                    let (x, y): (i64, i64) = (x.parse().unwrap(), y.parse().unwrap());
                    assert!(
                        x >= x0 && y > y0 && y < y1,
                        "{name}: {xy} outside {x0}, {y0}..{y1}"
                    );
                }
            }
        }
        // (b): a peak at infinity is labelled as such, at the right edge.
        assert!(svg_of(&svgs, "fig5b-control.svg").contains("at f -&gt; inf"));
        // (a): an infinite peak gets no marker label, the bound is still drawn.
        let a_svg = svg_of(&svgs, "fig5a-weighted-error.svg");
        assert!(!a_svg.contains("peak ") && a_svg.contains("gamma_1 = 0.016"));
        // (c): bound off, so neither bound nor band.
        let c_svg = svg_of(&svgs, "fig5c-disturbance.svg");
        assert!(!c_svg.contains("gamma_3") && band_widths(c_svg).is_empty());
        assert!(c_svg.contains("peak 0.00281"));
    }

    #[test]
    fn plot_number_formats() {
        assert_eq!(sig(0.008017, 3), "0.00802");
        assert_eq!(sig(16.6995, 3), "16.7");
        assert_eq!(sig(1.002486, 5), "1.0025");
        assert_eq!(sig(17559.77, 3), "17560");
        assert_eq!(sig(2.5e-7, 3), "2.50e-7");
        assert_eq!(fmt_hz_tick(&0.01), "0.01");
        assert_eq!(fmt_hz_tick(&1000.0), "1000");
        let r = db_range([-62.0, -23.0].into_iter(), &[-35.9], 20.0);
        assert!(
            r.start <= -62.0 && r.end >= -23.0 && r.start % 10.0 == 0.0,
            "{r:?}"
        );
        let r = db_range([-0.02, 0.0].into_iter(), &[0.0], 0.5);
        assert!(
            r.start < -0.2 && r.end > 0.2 && r.end - r.start < 1.0,
            "{r:?}"
        );
    }
}
