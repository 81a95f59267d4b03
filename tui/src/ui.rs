//! Drawing the dashboard: header, the four charts, the status panels, the message and
//! key lines, and the help and disconnected overlays. Pure functions of the
//! [`App`]: what is drawn is what the snapshot tests see.

mod charts;
mod overlay;
mod panels;

use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;

use sea_driver::telemetry::LoopState;

use crate::app::{App, Connection, Level};

/// Draws the whole screen.
pub fn render(f: &mut Frame, app: &App) {
    let area = f.area();
    let [header, body, message, keys] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Min(0),
        Constraint::Length(1),
        Constraint::Length(1),
    ])
    .areas(area);
    f.render_widget(Paragraph::new(header_line(app)), header);
    let side_w = match area.width {
        0..100 => 33,
        100..140 => 40,
        _ => 48,
    };
    let [chart_area, side] =
        Layout::horizontal([Constraint::Min(20), Constraint::Length(side_w)]).areas(body);
    charts::render(f, chart_area, app);
    panels::render(f, side, app);
    f.render_widget(Paragraph::new(message_line(app)), message);
    f.render_widget(Paragraph::new(keys_line(app, area.width)), keys);
    match &app.connection {
        Connection::Connected => {}
        c => overlay::connection(f, chart_area, app, c),
    }
    if app.help {
        overlay::help(f, area, app);
    }
}

/// Style of a loop state badge.
fn state_style(s: Option<LoopState>) -> Style {
    let (fg, bg) = match s {
        Some(LoopState::Running) => (Color::Black, Color::Green),
        Some(LoopState::Enabling | LoopState::Ramping | LoopState::Disabling) => {
            (Color::Black, Color::Yellow)
        }
        Some(LoopState::Holding) => (Color::Black, Color::Cyan),
        Some(LoopState::QuickStop | LoopState::Fault) => (Color::White, Color::Red),
        Some(LoopState::Idle) | None => (Color::Black, Color::Gray),
    };
    Style::new().fg(fg).bg(bg).add_modifier(Modifier::BOLD)
}

/// Upper-case label of a loop state for the operator.
fn state_label(s: LoopState) -> &'static str {
    match s {
        LoopState::Idle => "IDLE",
        LoopState::Enabling => "ENABLING",
        LoopState::Running => "RUNNING",
        LoopState::Ramping => "RAMPING",
        LoopState::Holding => "HOLDING",
        LoopState::QuickStop => "QUICK STOP",
        LoopState::Disabling => "DISABLING",
        LoopState::Fault => "FAULT",
    }
}

/// Style of the drive's CiA 402 state text.
fn drive_style(s: Option<&str>) -> Style {
    match s {
        Some("operation enabled") => Style::new().fg(Color::Green),
        Some("quick stop active") => Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        Some(s) if s.contains("fault") => Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        Some(_) => Style::new().fg(Color::Yellow),
        None => Style::new().fg(Color::DarkGray),
    }
}

fn level_style(l: Level) -> Style {
    match l {
        Level::Info => Style::new(),
        Level::Warn => Style::new().fg(Color::Yellow),
        Level::Error => Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
    }
}

fn header_line(app: &App) -> Line<'static> {
    let dim = Style::new().fg(Color::DarkGray);
    let mut spans = vec![
        Span::styled(
            " sea-tui ",
            Style::new()
                .fg(Color::Black)
                .bg(Color::White)
                .add_modifier(Modifier::BOLD),
        ),
        Span::raw(" "),
        Span::raw(app.source.clone()),
        Span::raw(" "),
    ];
    let (link, style) = match &app.connection {
        Connection::Connected if app.stale => ("STALE", Style::new().fg(Color::Yellow)),
        Connection::Connected => ("● live", Style::new().fg(Color::Green)),
        Connection::Connecting { .. } => ("connecting", Style::new().fg(Color::Yellow)),
        Connection::Disconnected { .. } => (
            "DISCONNECTED",
            Style::new()
                .fg(Color::White)
                .bg(Color::Red)
                .add_modifier(Modifier::BOLD),
        ),
    };
    spans.push(Span::styled(link, style));
    if app.view_only {
        spans.push(Span::styled(" view", Style::new().fg(Color::Cyan)));
    }
    spans.push(Span::styled(" │ ", dim));
    match app.last {
        Some(s) => spans.push(Span::raw(format!("t={:.3}s", s.t_s))),
        None => spans.push(Span::styled("t=–", dim)),
    }
    spans.push(Span::styled(" │ ", dim));
    let st = app.loop_state();
    spans.push(Span::styled(
        format!(" {} ", st.map_or("NO DATA", state_label)),
        state_style(st),
    ));
    spans.push(Span::styled(" │ ", dim));
    spans.push(Span::raw(format!("win {} s", app.window_s)));
    if app.paused {
        spans.push(Span::raw(" "));
        spans.push(Span::styled(
            " PAUSED ",
            Style::new().fg(Color::Black).bg(Color::Yellow),
        ));
    }
    Line::from(spans)
}

fn message_line(app: &App) -> Line<'static> {
    if let Some(problem) = app.protocol_problem() {
        return Line::from(Span::styled(
            format!(" {problem}"),
            level_style(Level::Error),
        ));
    }
    match &app.message {
        Some(m) => Line::from(Span::styled(format!(" {}", m.text), level_style(m.level))),
        None => Line::from(Span::styled(
            " ready: Enter enables, e is the emergency stop",
            Style::new().fg(Color::DarkGray),
        )),
    }
}

fn keys_line(app: &App, width: u16) -> Line<'static> {
    let wide = width >= 100;
    let k = Style::new().fg(Color::Black).bg(Color::Gray);
    let e = Style::new()
        .fg(Color::White)
        .bg(Color::Red)
        .add_modifier(Modifier::BOLD);
    let mut spans = Vec::new();
    let mut key = |key: &'static str, what: &'static str, style: Style| {
        spans.push(Span::styled(key, style));
        spans.push(Span::raw(what));
    };
    key("e", " E-STOP ", e);
    // Keys that would be refused are not offered.
    if !app.view_only && app.incompatible.is_none() {
        key(
            "Enter",
            if wide { " enable/switch " } else { " enable " },
            k,
        );
        key(if wide { "Space" } else { "Spc" }, " stop ", k);
        key("←→", " ctrl ", k);
        key("c", " reset ", k);
        key("r", " rec ", k);
    }
    key("p", " pause ", k);
    key("+-", if wide { " window " } else { " " }, k);
    key("?", " help ", k);
    key("q", " quit", k);
    Line::from(spans)
}

/// `v` with `sig` significant digits and a sign, compact: `+0.01234`, `-1.234e-4`,
/// `+12.34`; `–` for NaN.
pub(crate) fn fmt_sig(v: f64, sig: usize) -> String {
    if !v.is_finite() {
        return "–".into();
    }
    if v == 0.0 {
        return format!("{:.*}", sig.saturating_sub(1), 0.0);
    }
    let mag = v.abs().log10().floor() as i32;
    if !(-3..=5).contains(&mag) {
        return format!("{v:+.*e}", sig.saturating_sub(1));
    }
    let decimals = (sig as i32 - 1 - mag).max(0) as usize;
    format!("{v:+.decimals$}")
}

/// Centered rectangle of at most `w` x `h` inside `area`.
fn centered(area: Rect, w: u16, h: u16) -> Rect {
    let w = w.min(area.width);
    let h = h.min(area.height);
    Rect::new(
        area.x + (area.width - w) / 2,
        area.y + (area.height - h) / 2,
        w,
        h,
    )
}

#[cfg(test)]
mod tests;
