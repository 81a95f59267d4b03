//! What covers the charts: the disconnected (or connecting) banner and the help screen.

use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, BorderType, Borders, Clear, Paragraph, Wrap};

use super::centered;
use crate::app::{App, Connection};

/// The banner over `area` when not connected.
pub(super) fn connection(f: &mut Frame, area: Rect, app: &App, c: &Connection) {
    let (title, color, lines) = match c {
        Connection::Connected => return,
        Connection::Connecting { attempt } => (
            " connecting ",
            Color::Yellow,
            vec![
                Line::from(format!("connecting to {}", app.source)),
                Line::from(format!("attempt {attempt}…")),
            ],
        ),
        Connection::Disconnected { reason, attempt } => (
            " DISCONNECTED ",
            Color::Red,
            vec![
                Line::from(Span::styled(
                    "DISCONNECTED from the driver",
                    Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
                )),
                Line::from(reason.clone()),
                Line::from(format!("retrying (attempt {attempt}); q quits")),
                Line::from("the values shown are the last received"),
            ],
        ),
    };
    let h = lines.len() as u16 + 2;
    let r = centered(area, area.width.saturating_sub(4).min(60), h);
    f.render_widget(Clear, r);
    f.render_widget(
        Paragraph::new(lines).wrap(Wrap { trim: true }).block(
            Block::new()
                .borders(Borders::ALL)
                .border_type(BorderType::Thick)
                .border_style(Style::new().fg(color))
                .title(title),
        ),
        r,
    );
}

/// The help screen over `area`.
pub(super) fn help(f: &mut Frame, area: Rect, app: &App) {
    let key = |k: &'static str, what: &'static str| {
        Line::from(vec![
            Span::styled(
                format!(" {k:<11}"),
                Style::new().add_modifier(Modifier::BOLD),
            ),
            Span::raw(what),
        ])
    };
    let mut lines = vec![
        key("e", "EMERGENCY STOP: quick stop now (any screen)"),
        key("Enter", "enable; or switch to the chosen controller"),
        key("Space", "stop: ramp omega_d to zero and hold"),
        key("Left/Right", "choose a loaded controller (stiffness)"),
        key("c", "reset after a fault or an e-stop"),
        key("r", "recording on/off"),
        key("p", "pause the charts (the loop keeps running)"),
        key("+ / -", "chart window longer / shorter"),
        key("?  Esc", "close this help"),
        key("q", "quit (the driver keeps running)"),
    ];
    lines.push(Line::from(""));
    lines.push(Line::from(Span::styled(
        " Switching happens only at rest (idle, holding,",
        Style::new().fg(Color::Cyan),
    )));
    lines.push(Line::from(Span::styled(
        " quick stop, fault): the driver refuses otherwise.",
        Style::new().fg(Color::Cyan),
    )));
    if app.view_only {
        lines.push(Line::from(Span::styled(
            " --view: read-only, commands are not sent.",
            Style::new().fg(Color::Yellow),
        )));
    }
    let h = lines.len() as u16 + 2;
    let r = centered(area, 58, h);
    f.render_widget(Clear, r);
    f.render_widget(
        Paragraph::new(lines).block(
            Block::new()
                .borders(Borders::ALL)
                .border_style(Style::new().fg(Color::Cyan))
                .title(" help "),
        ),
        r,
    );
}
