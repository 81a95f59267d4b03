//! The four live charts: tau_h with tau_d, e, omega_d with its saturation lines, and
//! phi_h, over the chosen window of loop time, min/max-decimated per screen column.

use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Borders, Chart, Dataset, GraphType};

use super::fmt_sig;
use crate::app::App;
use crate::history::{SIGNALS, Signal, y_range};

/// Width of the y-axis labels, columns.
const Y_LABEL_W: u16 = 8;

/// Braille dots per cell, horizontally.
const DOTS_PER_COLUMN: usize = 2;

struct Series {
    signal: Signal,
    name: &'static str,
    color: Color,
}

struct Panel {
    series: &'static [Series],
    unit: &'static str,
    /// Smallest y span shown, in the unit.
    min_span: f64,
}

const TAU_H: Series = Series {
    signal: Signal::TauH,
    name: "tau_h",
    color: Color::Yellow,
};
const TAU_D: Series = Series {
    signal: Signal::TauD,
    name: "tau_d",
    color: Color::Cyan,
};
const PANELS: [Panel; 4] = [
    Panel {
        series: &[TAU_H, TAU_D],
        unit: "Nm",
        min_span: 2e-3,
    },
    Panel {
        series: &[Series {
            signal: Signal::E,
            name: "e",
            color: Color::Magenta,
        }],
        unit: "Nm",
        min_span: 2e-4,
    },
    Panel {
        series: &[Series {
            signal: Signal::OmegaD,
            name: "omega_d",
            color: Color::Green,
        }],
        unit: "rad/s",
        min_span: 1.0,
    },
    Panel {
        series: &[Series {
            signal: Signal::PhiH,
            name: "phi_h",
            color: Color::LightBlue,
        }],
        unit: "rad",
        min_span: 0.02,
    },
];

/// Draws the charts into `area`.
pub(super) fn render(f: &mut Frame, area: Rect, app: &App) {
    // The last chart also carries the time axis (two rows): give it those.
    let mut rows: Vec<Rect> = Layout::vertical([Constraint::Fill(1); 4])
        .split(Rect {
            height: area.height.saturating_sub(2),
            ..area
        })
        .to_vec();
    if let Some(last) = rows.last_mut() {
        last.height = (area.y + area.height).saturating_sub(last.y);
    }
    let t1 = app.history.last_t().unwrap_or(app.window_s);
    let t0 = t1 - app.window_s;
    let omega_max = app.hello.as_ref().map_or(44.0, |h| h.omega_max_rad_s);
    // All charts share the width: one decimation for all signals.
    let columns = usize::from(area.width.saturating_sub(Y_LABEL_W + 1)) * DOTS_PER_COLUMN;
    let mut all: [Vec<(f64, f64)>; SIGNALS] = Default::default();
    app.history.decimate(t0, t1, columns, &mut all);
    for (i, (panel, rect)) in PANELS.iter().zip(rows.iter()).enumerate() {
        let last_chart = i + 1 == PANELS.len();
        let data: Vec<&[(f64, f64)]> = panel
            .series
            .iter()
            .map(|s| all[s.signal.index()].as_slice())
            .collect();
        let is_omega = panel.series[0].signal == Signal::OmegaD;
        let bounds = if is_omega {
            [-1.15 * omega_max, 1.15 * omega_max]
        } else {
            y_range(data.iter().copied(), panel.min_span)
        };
        let mut title = Vec::new();
        for s in panel.series {
            let v = app.history.last(s.signal).unwrap_or(f64::NAN);
            title.push(Span::styled(
                format!(" {} ", s.name),
                Style::new().fg(s.color).add_modifier(Modifier::BOLD),
            ));
            title.push(Span::raw(fmt_sig(v, 4)));
        }
        title.push(Span::styled(
            format!(" [{}]", panel.unit),
            Style::new().fg(Color::DarkGray),
        ));
        if is_omega {
            title.push(Span::styled(
                format!(" sat ±{omega_max:.0}"),
                Style::new().fg(Color::Red),
            ));
        }
        if app.paused {
            title.push(Span::styled(" PAUSED", Style::new().fg(Color::Yellow)));
        }
        let sat = [
            [(t0, omega_max), (t1, omega_max)],
            [(t0, -omega_max), (t1, -omega_max)],
        ];
        let mut datasets: Vec<Dataset> = Vec::new();
        if is_omega {
            for line in &sat {
                datasets.push(
                    Dataset::default()
                        .data(line)
                        .marker(Marker::Braille)
                        .graph_type(GraphType::Line)
                        .style(Style::new().fg(Color::Red)),
                );
            }
        }
        for (s, d) in panel.series.iter().zip(data.iter().copied()) {
            datasets.push(
                Dataset::default()
                    .data(d)
                    .marker(Marker::Braille)
                    .graph_type(GraphType::Line)
                    .style(Style::new().fg(s.color)),
            );
        }
        let y_labels = [bounds[0], bounds[1]]
            .map(|v| Line::from(format!("{:>w$}", fmt_axis(v), w = usize::from(Y_LABEL_W))));
        let mut x_axis = Axis::default()
            .bounds([t0, t1])
            .style(Style::new().fg(Color::DarkGray));
        if last_chart {
            x_axis = x_axis.labels([format!("{t0:.1}s"), format!("{t1:.1}s")]);
        }
        let chart = Chart::new(datasets)
            .block(
                Block::new()
                    .borders(Borders::TOP)
                    .border_style(Style::new().fg(Color::DarkGray))
                    .title(Line::from(title)),
            )
            .legend_position(None)
            .x_axis(x_axis)
            .y_axis(
                Axis::default()
                    .bounds(bounds)
                    .labels(y_labels)
                    .style(Style::new().fg(Color::DarkGray)),
            );
        f.render_widget(chart, *rect);
    }
}

/// Axis label: short, signed only when negative.
fn fmt_axis(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else if a >= 1e-3 {
        let s = format!("{v:.4}");
        s.trim_end_matches('0').to_string()
    } else {
        format!("{v:.0e}")
    }
}

#[cfg(test)]
mod tests {
    use super::fmt_axis;

    #[test]
    fn axis_labels_are_short() {
        assert_eq!(fmt_axis(0.0), "0");
        assert_eq!(fmt_axis(-50.6), "-50.6");
        assert_eq!(fmt_axis(0.012), "0.012");
        assert_eq!(fmt_axis(-0.0002), "-2e-4");
        assert_eq!(fmt_axis(250.0), "250");
        assert!(["0.012", "-50.6", "-2e-4"].iter().all(|s| s.len() <= 8));
    }
}
