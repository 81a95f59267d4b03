//! The dashboard on a terminal: raw mode and the alternate screen (restored on quit, on
//! panic through ratatui's hook, and on SIGTERM/SIGHUP/SIGINT through a flag the loop
//! watches), keys handled as they come (an emergency stop is sent at once, not at the
//! next frame), the driver's messages drained continuously, and a redraw every 1/30 s
//! that skips ahead rather than falling behind.
//!
//! The terminal is read on its own thread: crossterm's reader spins inside `poll` once
//! the terminal has hung up (a closed tmux pane, a dropped ssh session), and the loop
//! must still see the hangup signal, quit, and leave the driver alone.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use ratatui::crossterm::event::{self, Event, KeyEventKind};

/// What the input thread reads.
enum Input {
    Event(Event),
    Gone(std::io::Error),
}

/// Reads the terminal on its own thread until it fails or the loop is gone.
fn spawn_input() -> std::io::Result<mpsc::Receiver<Input>> {
    let (tx, rx) = mpsc::channel();
    std::thread::Builder::new()
        .name("sea-tui-input".into())
        .spawn(move || {
            loop {
                let m = match event::read() {
                    Ok(e) => Input::Event(e),
                    Err(e) => Input::Gone(e),
                };
                let gone = matches!(m, Input::Gone(_));
                if tx.send(m).is_err() || gone {
                    return;
                }
            }
        })?;
    Ok(rx)
}
use tokio::runtime::Handle;

use crate::app::App;
use crate::client::Client;
use crate::ui;

/// How to run the dashboard.
#[derive(Debug, Clone)]
pub struct SessionOptions {
    /// The driver's socket.
    pub socket: PathBuf,
    /// What the header calls the source.
    pub source: String,
    /// Read-only.
    pub view_only: bool,
    /// Redraws per second.
    pub fps: f64,
}

/// Frame timing of a session.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct FrameStats {
    /// Frames drawn.
    pub frames: u64,
    /// Wall time of the session, s.
    pub seconds: f64,
    /// Time to lay out and render a frame into the buffer, us: p50, p99, max.
    pub render_us: [f64; 3],
    /// Time of the whole draw (render, diff, write to the terminal), us: p50, p99, max.
    pub draw_us: [f64; 3],
    /// Frames that started more than one period late.
    pub late_frames: u64,
}

fn percentiles(v: &mut [f64]) -> [f64; 3] {
    if v.is_empty() {
        return [f64::NAN; 3];
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    [at(0.5), at(0.99), v[v.len() - 1]]
}

/// Watches SIGTERM, SIGHUP and SIGINT: the first sets the returned flag (the dashboard
/// then quits normally, restores the terminal and stops the demo); if the process has
/// not ended [`sea_driver::termination::GRACE`] later (a thread busy computing, such as
/// the demo's controller checks), it restores the terminal, runs `cleanup` and exits
/// with 128 + the signal's number, saying so on stderr.
pub fn termination_flag(
    cleanup: impl FnOnce() + Send + 'static,
) -> std::io::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    sea_driver::termination::watch(
        "sea-tui",
        true,
        move |_| f.store(true, Ordering::SeqCst),
        move || {
            if TERMINAL_IN_USE.load(Ordering::SeqCst) {
                ratatui::restore();
            }
            cleanup();
        },
    )?;
    Ok(flag)
}

/// The terminal is in raw mode on the alternate screen (a hard exit restores it; a
/// headless demo has nothing to restore).
static TERMINAL_IN_USE: AtomicBool = AtomicBool::new(false);

/// Runs the dashboard until `q`, or `stop` turns true; restores the terminal.
pub fn run(opts: &SessionOptions, rt: &Handle, stop: &AtomicBool) -> std::io::Result<FrameStats> {
    let mut terminal = ratatui::try_init()?;
    TERMINAL_IN_USE.store(true, Ordering::SeqCst);
    let r = run_on(&mut terminal, opts, rt, stop);
    ratatui::restore();
    TERMINAL_IN_USE.store(false, Ordering::SeqCst);
    r
}

fn run_on(
    terminal: &mut ratatui::DefaultTerminal,
    opts: &SessionOptions,
    rt: &Handle,
    stop: &AtomicBool,
) -> std::io::Result<FrameStats> {
    let input = spawn_input()?;
    let (tx, rx) = mpsc::sync_channel(crate::client::EVENT_QUEUE);
    let client = Client::spawn(rt, opts.socket.clone(), opts.view_only, tx);
    let mut app = App::new(opts.source.clone(), opts.view_only);
    let period = Duration::from_secs_f64(1.0 / opts.fps.max(1.0));
    let start = Instant::now();
    let mut next_frame = start;
    let (mut render_us, mut draw_us) = (Vec::new(), Vec::new());
    let mut stats = FrameStats::default();
    loop {
        let now = Instant::now();
        let wait = next_frame.saturating_duration_since(now).min(period);
        let first = match input.recv_timeout(wait) {
            Ok(m) => Some(m),
            Err(mpsc::RecvTimeoutError::Timeout) => None,
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                return Err(std::io::Error::other("the terminal input ended"));
            }
        };
        if let Some(first) = first {
            // What the driver said first (an e-stop is timed from the newest sample),
            // then every pending input, then send at once.
            while let Ok(ev) = rx.try_recv() {
                app.on_client(ev);
            }
            let mut next = Some(first);
            while let Some(m) = next {
                match m {
                    Input::Event(Event::Key(k)) if k.kind != KeyEventKind::Release => app.on_key(k),
                    Input::Event(Event::Resize(..)) => next_frame = Instant::now(),
                    Input::Event(_) => {}
                    Input::Gone(e) => return Err(e),
                }
                next = input.try_recv().ok();
            }
            for line in app.take_outbox() {
                client.send(line);
            }
        }
        while let Ok(ev) = rx.try_recv() {
            app.on_client(ev);
        }
        for line in app.take_outbox() {
            client.send(line);
        }
        if app.should_quit() || stop.load(Ordering::SeqCst) {
            break;
        }
        let now = Instant::now();
        if now >= next_frame {
            if now.duration_since(next_frame) > period {
                stats.late_frames += 1;
            }
            app.tick(now);
            let mut render = Duration::ZERO;
            let t = Instant::now();
            terminal.draw(|f| {
                let t = Instant::now();
                ui::render(f, &app);
                render = t.elapsed();
            })?;
            draw_us.push(t.elapsed().as_secs_f64() * 1e6);
            render_us.push(render.as_secs_f64() * 1e6);
            stats.frames += 1;
            next_frame += period;
            if next_frame < now {
                // Behind (a host stall): skip the missed frames, do not catch up.
                next_frame = now + period;
            }
        }
    }
    stats.seconds = start.elapsed().as_secs_f64();
    stats.render_us = percentiles(&mut render_us);
    stats.draw_us = percentiles(&mut draw_us);
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::percentiles;

    #[test]
    fn frame_time_percentiles() {
        let mut v: Vec<f64> = (1..=1000).map(f64::from).collect();
        assert_eq!(percentiles(&mut v), [501.0, 990.0, 1000.0]);
        assert!(percentiles(&mut []).iter().all(|x| x.is_nan()));
    }
}
