//! The status column: drive and nodes, the controller, loop timing and bus load, the
//! running Table 2 metrics, the recording, the faults, and the event log below them when
//! there is room.

use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Paragraph};

use sea_driver::protocol::ControllerInfo;

use super::{drive_style, level_style, state_label, state_style};
use crate::app::App;

/// Draws the column into `area`.
pub(super) fn render(f: &mut Frame, area: Rect, app: &App) {
    let block = Block::new()
        .borders(Borders::LEFT)
        .border_style(Style::new().fg(Color::DarkGray));
    let inner = block.inner(area);
    f.render_widget(block, area);
    let w = usize::from(inner.width);
    let mut lines = fit(status_lines(app, w), usize::from(inner.height));
    let room = usize::from(inner.height).saturating_sub(lines.len());
    if room >= 3 {
        lines.push(heading("Events", w));
        let n = room - 1;
        let skip = app.log.len().saturating_sub(n);
        for l in app.log.iter().skip(skip) {
            lines.push(Line::from(Span::styled(
                clip(&format!(" {}", l.text), w),
                level_style(l.level),
            )));
        }
    }
    f.render_widget(Paragraph::new(lines), inner);
}

fn dim() -> Style {
    Style::new().fg(Color::DarkGray)
}

fn heading(title: &str, w: usize) -> Line<'static> {
    let rest = w.saturating_sub(title.chars().count() + 3);
    Line::from(vec![
        Span::styled("─ ", dim()),
        Span::styled(
            title.to_string(),
            Style::new().fg(Color::White).add_modifier(Modifier::BOLD),
        ),
        Span::styled(format!(" {}", "─".repeat(rest)), dim()),
    ])
}

/// `s` cut to `w` characters (with `…` when cut).
fn clip(s: &str, w: usize) -> String {
    if s.chars().count() <= w {
        s.to_string()
    } else {
        let mut t: String = s.chars().take(w.saturating_sub(1)).collect();
        t.push('…');
        t
    }
}

/// `s` broken at spaces into rows of at most `w` characters (a longer word is cut).
fn wrap(s: &str, w: usize) -> Vec<String> {
    let mut rows: Vec<String> = Vec::new();
    let mut cur = String::new();
    for word in s.split_whitespace() {
        let n = cur.chars().count();
        if n > 0 && n + 1 + word.chars().count() > w {
            rows.push(std::mem::take(&mut cur));
        }
        if !cur.is_empty() {
            cur.push(' ');
        }
        cur.push_str(word);
    }
    if !cur.is_empty() {
        rows.push(cur);
    }
    rows.into_iter().map(|r| clip(&r, w)).collect()
}

fn num(v: f64, decimals: usize) -> String {
    if v.is_finite() {
        format!("{v:.decimals$}")
    } else {
        "–".into()
    }
}

fn kv(label: &str, value: String, style: Style) -> Vec<Span<'static>> {
    vec![
        Span::styled(format!(" {label} "), dim()),
        Span::styled(value, style),
    ]
}

/// A line of the status column; `optional` ones go first when the column is short.
type Row = (Line<'static>, bool);

/// Drops optional rows, last first, until `rows` fit in `height`.
fn fit(mut rows: Vec<Row>, height: usize) -> Vec<Line<'static>> {
    let mut i = rows.len();
    while rows.len() > height && i > 0 {
        i -= 1;
        if rows[i].1 {
            rows.remove(i);
        }
    }
    rows.into_iter().map(|r| r.0).collect()
}

/// Collects rows: `push` for the essential ones, `opt` for those that may go.
#[derive(Default)]
struct Rows(Vec<Row>);

impl Rows {
    fn push(&mut self, l: Line<'static>) {
        self.0.push((l, false));
    }
    fn opt(&mut self, l: Line<'static>) {
        self.0.push((l, true));
    }
}

fn faults(out: &mut Rows, app: &App, w: usize) {
    out.push(heading(&format!("Faults ({})", app.faults.len()), w));
    if app.faults.is_empty() {
        out.push(Line::from(Span::styled(" none", dim())));
    } else {
        let red = Style::new().fg(Color::Red);
        let shown = app.faults.len().min(3);
        for fault in &app.faults[app.faults.len() - shown..] {
            let text = fault.replace(" FAULT:", "").replace("; motor stopped", "");
            // Time and cause on the first row, the rest of the cause on a second.
            let mut rows = wrap(&text, w.saturating_sub(1)).into_iter();
            if let Some(first) = rows.next() {
                out.push(Line::from(Span::styled(format!(" {first}"), red)));
            }
            let rest: Vec<String> = rows.collect();
            if !rest.is_empty() {
                out.push(Line::from(Span::styled(
                    clip(&format!("   {}", rest.join(" ")), w),
                    red,
                )));
            }
        }
    }
}

/// The sections: drive, faults when there are any, controller, loop, Table 2,
/// recording, and "no faults" last; 21 rows at 80x24 hold the essential ones.
fn status_lines(app: &App, w: usize) -> Vec<Row> {
    let mut out = Rows::default();
    let st = app.status.as_ref();

    // Drive and nodes.
    out.push(heading("Drive", w));
    let drive = app.drive_state();
    out.push(Line::from(kv(
        "CiA 402",
        clip(drive.as_deref().unwrap_or("unknown"), w.saturating_sub(9)),
        drive_style(drive.as_deref()),
    )));
    let ls = app.loop_state();
    let mut l = kv("loop", String::new(), Style::new());
    l.pop();
    l.push(Span::styled(
        format!(" {} ", ls.map_or("–", state_label)),
        state_style(ls),
    ));
    out.push(Line::from(l));
    match st.filter(|_| app.connected()) {
        Some(s) if !s.nodes.is_empty() => {
            for n in &s.nodes {
                let nmt = n.nmt.clone().unwrap_or_else(|| "no heartbeat".into());
                let ok = n.nmt.as_deref() == Some("Operational");
                let age = n
                    .heartbeat_age_ms
                    .map_or("–".into(), |a| format!("{a:.0} ms"));
                let text = format!(" n{} {:<7} {nmt} hb {age}", n.id, n.role);
                let style = if ok {
                    Style::new()
                } else {
                    Style::new().fg(Color::Yellow)
                };
                out.push(Line::from(Span::styled(clip(&text, w), style)));
            }
        }
        _ => out.push(Line::from(Span::styled(" nodes: no status yet", dim()))),
    }

    if !app.faults.is_empty() {
        faults(&mut out, app, w);
    }

    // Controller.
    let hello = app.hello.as_ref();
    let n = hello.map_or(0, |h| h.controllers.len());
    let active = app.active_controller();
    let title = match active {
        Some(a) if n > 0 => format!("Controller {}/{n}", a + 1),
        _ => "Controller".to_string(),
    };
    out.push(heading(&title, w));
    let rate = hello.map_or(f64::NAN, |h| h.rate_hz);
    match active.and_then(|a| hello?.controllers.get(a)) {
        Some(c) => controller_lines(&mut out, c, rate, w),
        None => out.push(Line::from(Span::styled(" none known yet", dim()))),
    }
    if let (Some(h), Some(a)) = (hello, active)
        && app.selected != a
        && let Some(c) = h.controllers.get(app.selected)
    {
        let at_rest = ls.is_some_and(|s| s.at_rest());
        let how = if at_rest {
            "Enter switches"
        } else {
            "stop first"
        };
        out.push(Line::from(Span::styled(
            clip(
                &format!(
                    " ▶ {}: {} Zd/Ks {:.2}, {how}",
                    app.selected + 1,
                    c.name,
                    c.zd_ratio
                ),
                w,
            ),
            Style::new().fg(Color::Black).bg(Color::Cyan),
        )));
    }

    // Loop timing and bus.
    out.push(heading("Loop", w));
    match st {
        Some(s) => {
            let t = &s.timing;
            out.push(Line::from(clip(
                &format!(
                    " late p99 {}us cycle p99 {}us",
                    num(t.late_us.p99, 0),
                    num(t.cycle_us.p99, 0)
                ),
                w,
            )));
            let bad = t.late_cycles > 0 || t.missing_cycles > 0 || s.samples_lost > 0;
            let style = if bad {
                Style::new().fg(Color::Yellow)
            } else {
                Style::new()
            };
            out.push(Line::from(Span::styled(
                clip(
                    &format!(
                        " late {} miss {} lost {} bus {}%",
                        t.late_cycles,
                        t.missing_cycles,
                        s.samples_lost,
                        num(s.bus_load_percent, 1)
                    ),
                    w,
                ),
                style,
            )));
        }
        None => out.push(Line::from(Span::styled(" no status yet", dim()))),
    }

    // Table 2.
    out.push(heading("Table 2 (running)", w));
    match st {
        Some(s) => {
            let m = &s.metrics;
            out.push(Line::from(clip(
                &format!(
                    " max|e| {} Nm SSE {}",
                    num(m.max_abs_e_nm, 5),
                    num(m.sse_nm2, 5)
                ),
                w,
            )));
            let snr = if m.snr_omega_d_db.is_finite() {
                format!("{:.1} dB", m.snr_omega_d_db)
            } else {
                "at end".into()
            };
            out.push(Line::from(clip(
                &format!(" max|omega_d| {} rad/s", num(m.max_abs_omega_d_rad_s, 2)),
                w,
            )));
            out.opt(Line::from(clip(&format!(" SNR of omega_d {snr}"), w)));
        }
        None => out.push(Line::from(Span::styled(" no status yet", dim()))),
    }

    // Recording.
    out.push(heading("Recording", w));
    match st.and_then(|s| s.recording.as_ref().map(|r| (r, s.records))) {
        Some((file, records)) => {
            let name = std::path::Path::new(file)
                .file_name()
                .map_or(file.clone(), |n| n.to_string_lossy().into_owned());
            out.push(Line::from(Span::styled(
                clip(&format!(" ● ON {name} {records} rec"), w),
                Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
            )));
        }
        None => out.push(Line::from(Span::styled(" off (r starts)", dim()))),
    }

    if app.faults.is_empty() {
        faults(&mut out, app, w);
    }
    out.0
}

fn controller_lines(out: &mut Rows, c: &ControllerInfo, rate: f64, w: usize) {
    out.push(Line::from(Span::styled(
        clip(&format!(" {}", c.name), w),
        Style::new().add_modifier(Modifier::BOLD),
    )));
    let (pass, style) = if c.passive_at_rate {
        ("yes", Style::new().fg(Color::Green))
    } else {
        (
            "NO",
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        )
    };
    let mut l = vec![Span::raw(format!(
        " Zd/Ks {:.2} passive@{}Hz ",
        c.zd_ratio,
        num(rate, 0)
    ))];
    l.push(Span::styled(pass, style));
    out.push(Line::from(l));
    if c.family_failing > 0 {
        // Only under --allow-nonrobust: a study, said where the operator looks.
        out.push(Line::from(Span::styled(
            clip(
                &format!(
                    " NOT ROBUST: fails {}/{} plants",
                    c.family_failing, c.family_plants
                ),
                w,
            ),
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        )));
    }
    let margin = c.design_bounds.as_ref().map(|b| b.min_env_damping);
    out.opt(Line::from(clip(
        &format!(
            " b_def {} N s/m (max {})",
            num(c.b_def_n_s_per_m, 3),
            margin.map_or("–".into(), |m| num(m, 1))
        ),
        w,
    )));
    if let Some(b) = &c.design_bounds {
        // gamma_4 and gamma_6 are off unless a design sets them.
        let g = |name: &str, v: Option<f64>| v.map(|v| format!("{name} {}", short(v)));
        let parts: Vec<String> = [
            g("g1", Some(b.gamma_1)),
            g("g2", Some(b.gamma_2)),
            g("g3", Some(b.gamma_3)),
            g("g4", b.gamma_4),
            g("g5", Some(b.gamma_5)),
            g("g6", b.gamma_6),
        ]
        .into_iter()
        .flatten()
        .collect();
        out.opt(Line::from(clip(&format!(" bounds {}", parts.join(" ")), w)));
    }
}

/// A bound in few characters: `0.016`, `44`, `0.3`.
fn short(v: f64) -> String {
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

#[cfg(test)]
mod tests {
    use super::{clip, fit, short, wrap};
    use ratatui::text::Line;

    #[test]
    fn clips_and_shortens() {
        assert_eq!(clip("abcdef", 4), "abc…");
        assert_eq!(clip("abc", 4), "abc");
        assert_eq!(short(44.0), "44");
        assert_eq!(short(0.016), "0.016");
        assert_eq!(short(0.3), "0.3");
        assert_eq!(
            wrap("t=1s heartbeat of node 2", 12),
            ["t=1s", "heartbeat of", "node 2"]
        );
        assert_eq!(wrap("abcdefghij", 4), ["abc…"]);
    }

    #[test]
    fn optional_rows_go_last_first_when_short() {
        let rows = vec![
            (Line::from("a"), false),
            (Line::from("b"), true),
            (Line::from("c"), false),
            (Line::from("d"), true),
        ];
        let kept = |h| {
            fit(rows.clone(), h)
                .iter()
                .map(|l| l.to_string())
                .collect::<Vec<_>>()
        };
        assert_eq!(kept(4), ["a", "b", "c", "d"]);
        assert_eq!(kept(3), ["a", "b", "c"]);
        assert_eq!(
            kept(1),
            ["a", "c"],
            "essential rows stay (clipped by the widget)"
        );
    }
}
