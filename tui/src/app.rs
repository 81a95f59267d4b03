//! The dashboard's state: what the driver said last, the chart history, the operator's
//! selection and messages; and what each key does. No terminal and no socket here: the
//! run loop feeds it [`ClientEvent`]s and keys and sends what it queues.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use sea_canopen::cia402;

use sea_driver::protocol::{ClientCommand, Hello, PROTOCOL_VERSION, ServerMessage, Status};
use sea_driver::telemetry::{Event, LoopState, Sample};

use crate::client::ClientEvent;
use crate::history::{History, WINDOWS_S};

/// Lines of driver events and dashboard messages kept for the log panel.
const LOG_LINES: usize = 200;

/// With no message from the driver for this long, the data is shown as stale.
const STALE_AFTER: Duration = Duration::from_secs(1);

/// The link to the driver.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Connection {
    /// Not connected yet (start-up).
    Connecting {
        /// Attempts so far.
        attempt: u32,
    },
    /// Connected: the driver's messages are arriving.
    Connected,
    /// The driver went away or is not there; retrying.
    Disconnected {
        /// Why.
        reason: String,
        /// Attempts since the connection was lost.
        attempt: u32,
    },
}

/// How a message is shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// Normal.
    Info,
    /// Worth a look.
    Warn,
    /// A refusal, a fault.
    Error,
}

/// A line of the log, or the message line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine {
    /// The text.
    pub text: String,
    /// Its level.
    pub level: Level,
}

/// The last emergency stop sent from this dashboard, timed in the driver's loop time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstopTiming {
    /// Loop time of the newest sample when the key was pressed, s.
    pub sent_t_s: f64,
    /// Loop time of the first sample showing the drive in quick stop, s.
    pub seen_t_s: Option<f64>,
}

/// The dashboard.
#[derive(Debug)]
pub struct App {
    /// What it is connected to, for the header (`demo` or the socket path).
    pub source: String,
    /// `--view`: no command that acts is sent.
    pub view_only: bool,
    /// The link.
    pub connection: Connection,
    /// The driver's hello.
    pub hello: Option<Hello>,
    /// The driver speaks this other protocol version: nothing is decoded and no
    /// command that acts is sent.
    pub incompatible: Option<u32>,
    /// Why the driver's last unreadable line could not be read (until a reconnection).
    pub unreadable: Option<String>,
    /// The driver's last status.
    pub status: Option<Status>,
    /// The newest sample.
    pub last: Option<Sample>,
    /// What the charts draw.
    pub history: History,
    /// Chart window, s.
    pub window_s: f64,
    /// Charts frozen (the loop keeps running).
    pub paused: bool,
    /// The controller Left/Right chose.
    pub selected: usize,
    /// The help screen is shown.
    pub help: bool,
    /// Faults with their times and causes.
    pub faults: Vec<String>,
    /// Driver events and dashboard messages, newest last.
    pub log: VecDeque<LogLine>,
    /// The message line.
    pub message: Option<LogLine>,
    /// Messages the driver dropped because this dashboard fell behind.
    pub lagged: u64,
    /// The last emergency stop's timing.
    pub estop: Option<EstopTiming>,
    /// No message from the driver for a while.
    pub stale: bool,
    selection_touched: bool,
    pending: BTreeMap<u64, ClientCommand>,
    next_id: u64,
    outbox: Vec<String>,
    quit: bool,
    last_rx: Option<Instant>,
}

impl App {
    /// A dashboard for `source`, read-only with `view_only`.
    pub fn new(source: impl Into<String>, view_only: bool) -> Self {
        Self {
            source: source.into(),
            view_only,
            connection: Connection::Connecting { attempt: 0 },
            hello: None,
            incompatible: None,
            unreadable: None,
            status: None,
            last: None,
            history: History::default(),
            window_s: 10.0,
            paused: false,
            selected: 0,
            help: false,
            faults: Vec::new(),
            log: VecDeque::new(),
            message: None,
            lagged: 0,
            estop: None,
            stale: false,
            selection_touched: false,
            pending: BTreeMap::new(),
            next_id: 1,
            outbox: Vec::new(),
            quit: false,
            last_rx: None,
        }
    }

    /// The operator asked to quit.
    pub fn should_quit(&self) -> bool {
        self.quit
    }

    /// The command lines to send now.
    pub fn take_outbox(&mut self) -> Vec<String> {
        std::mem::take(&mut self.outbox)
    }

    /// Connected to the driver.
    pub fn connected(&self) -> bool {
        self.connection == Connection::Connected
    }

    /// The line that says this dashboard cannot work with the driver (another protocol
    /// version, or lines it cannot read), shown in place of the message line.
    pub fn protocol_problem(&self) -> Option<String> {
        match (self.incompatible, &self.unreadable) {
            (Some(v), _) => Some(format!(
                "driver speaks protocol {v}, this sea-tui speaks {PROTOCOL_VERSION}: upgrade the older one; commands are disabled"
            )),
            (None, Some(why)) => Some(why.clone()),
            (None, None) => None,
        }
    }

    /// The loop's state: from the newest sample (every cycle), else the status.
    pub fn loop_state(&self) -> Option<LoopState> {
        if !self.connected() {
            return None;
        }
        self.last
            .map(|s| s.state)
            .or(self.status.as_ref().map(|s| s.state))
    }

    /// The drive's CiA 402 state: decoded from the newest sample's statusword (every
    /// cycle), else the status's.
    pub fn drive_state(&self) -> Option<String> {
        if !self.connected() {
            return None;
        }
        match self.last {
            Some(s) => Some(match cia402::State::from_statusword(s.statusword) {
                Some(st) => st.to_string(),
                None => format!("statusword {:#06x}", s.statusword),
            }),
            None => self.status.as_ref().and_then(|s| s.drive_state.clone()),
        }
    }

    /// Index of the controller in use.
    pub fn active_controller(&self) -> Option<usize> {
        self.last
            .map(|s| usize::from(s.controller))
            .or(self.status.as_ref().map(|s| usize::from(s.controller)))
    }

    /// Called before each frame: marks stale data.
    pub fn tick(&mut self, now: Instant) {
        self.stale = self.connected()
            && self
                .last_rx
                .is_some_and(|t| now.duration_since(t) > STALE_AFTER);
    }

    /// Something from the socket client.
    pub fn on_client(&mut self, ev: ClientEvent) {
        match ev {
            ClientEvent::Connecting { attempt } => {
                self.connection = Connection::Connecting { attempt };
            }
            ClientEvent::Connected => {
                self.connection = Connection::Connected;
                // A new connection says hello again: what the last one said is void.
                self.incompatible = None;
                self.unreadable = None;
                self.pending.clear();
                self.last_rx = Some(Instant::now());
                self.note(Level::Info, format!("connected to {}", self.source));
            }
            ClientEvent::Disconnected { reason, attempt } => {
                if self.connected() {
                    self.note(Level::Error, format!("disconnected: {reason}; retrying"));
                }
                for (_, c) in std::mem::take(&mut self.pending) {
                    self.note(
                        Level::Warn,
                        format!("{}: no reply (disconnected)", command_name(c)),
                    );
                }
                self.connection = Connection::Disconnected { reason, attempt };
            }
            ClientEvent::Untrusted { reason, attempt } => {
                // Said once, not at every retry.
                if !matches!(&self.connection, Connection::Disconnected { reason: r, .. } if *r == reason)
                {
                    self.note(Level::Error, reason.clone());
                }
                self.connection = Connection::Disconnected { reason, attempt };
            }
            ClientEvent::Malformed(why) => {
                // A driver whose messages no longer match sends such lines many times a
                // second: logged once, and shown until the next connection.
                if self.unreadable.as_ref() != Some(&why) {
                    self.log_line(Level::Error, why.clone());
                    self.unreadable = Some(why);
                }
            }
            ClientEvent::Dropped { messages } => self.note(
                Level::Warn,
                format!("this dashboard fell behind: {messages} driver messages dropped (the charts have a gap)"),
            ),
            ClientEvent::Incompatible { driver } => {
                self.incompatible = Some(driver);
                if let Some(line) = self.protocol_problem() {
                    self.note(Level::Error, line);
                }
            }
            ClientEvent::Message(m) => {
                self.last_rx = Some(Instant::now());
                self.on_message(m);
            }
        }
    }

    /// A message from the driver.
    pub fn on_message(&mut self, m: ServerMessage) {
        match m {
            ServerMessage::Hello(hello) => {
                // The version was checked by the client: this hello is this protocol's.
                let lockstep = if hello.lockstep { ", lockstep" } else { "" };
                self.note(
                    Level::Info,
                    format!(
                        "driver at {} Hz with {} controller(s){lockstep}",
                        hello.rate_hz,
                        hello.controllers.len()
                    ),
                );
                if self.selected >= hello.controllers.len() {
                    self.selected = 0;
                }
                self.hello = Some(hello);
            }
            ServerMessage::Samples { samples } => {
                for s in &samples {
                    self.on_sample(s);
                }
            }
            ServerMessage::Status(st) => {
                if st.faults.len() >= self.faults.len() {
                    self.faults = st.faults.clone();
                }
                if !self.selection_touched {
                    self.selected = usize::from(st.controller);
                }
                self.status = Some(*st);
            }
            ServerMessage::Event { event, text } => {
                let level = match event {
                    Event::Fault { .. } | Event::Emcy { .. } => Level::Error,
                    Event::Warning { .. } => Level::Warn,
                    _ => Level::Info,
                };
                match event {
                    Event::Fault { .. } => self.faults.push(text.clone()),
                    Event::ControllerSwitched { index, .. } => {
                        self.selected = usize::from(index);
                        self.selection_touched = false;
                    }
                    _ => {}
                }
                self.log_line(level, text);
            }
            ServerMessage::RecordingStopped {
                path,
                records,
                lost,
                cause,
            } => self.note(
                Level::Error,
                format!(
                    "recording {path} STOPPED: {cause}; it holds {records} whole records, {lost} lost; the actuator runs on (r starts a new one once the cause is fixed)"
                ),
            ),
            ServerMessage::Bye { reason } => {
                self.note(Level::Error, format!("the driver closes this connection: {reason}"));
            }
            ServerMessage::Reply { id, ok, error, .. } => {
                let Some(cmd) = id.and_then(|id| self.pending.remove(&id)) else {
                    if id == Some(0) {
                        let text = if ok {
                            "view mode: the driver refuses this connection's commands".to_string()
                        } else {
                            format!("view mode refused: {}", error.unwrap_or_default())
                        };
                        self.note(Level::Info, text);
                    }
                    return;
                };
                if ok {
                    let text = match cmd {
                        ClientCommand::Controller { index, .. } => {
                            let n = u16::from(index) + 1;
                            format!("controller {n} in use (switched at rest)")
                        }
                        c => format!("{}: accepted", command_name(c)),
                    };
                    self.note(Level::Info, text);
                } else {
                    let why = error.unwrap_or_else(|| "no reason given".into());
                    let hint = match cmd {
                        ClientCommand::Controller { .. } => {
                            " (the driver switches only at rest: idle, holding, quick stop or fault; press Space to stop first)"
                        }
                        ClientCommand::Enable { .. } => {
                            " (after a fault or an e-stop press c to reset first)"
                        }
                        _ => "",
                    };
                    self.note(
                        Level::Error,
                        format!("{} refused by the driver: {why}{hint}", command_name(cmd)),
                    );
                }
            }
            ServerMessage::Lagged { messages } => {
                self.lagged += messages;
                self.note(
                    Level::Warn,
                    format!("the dashboard fell behind: the driver dropped {messages} message(s)"),
                );
            }
        }
    }

    fn on_sample(&mut self, s: &Sample) {
        if let Some(last) = self.last
            && s.t_s < last.t_s
        {
            // A new driver run.
            self.history.clear();
            self.estop = None;
        }
        self.last = Some(*s);
        if !self.paused {
            self.history.push(s);
        }
        if let Some(e) = &mut self.estop
            && e.seen_t_s.is_none()
            && cia402::State::from_statusword(s.statusword) == Some(cia402::State::QuickStopActive)
        {
            e.seen_t_s = Some(s.t_s);
            let ms = (s.t_s - e.sent_t_s) * 1e3;
            self.note(
                Level::Warn,
                format!(
                    "e-stop: drive in quick stop at t={:.3}s, {ms:.0} ms of loop time after the key",
                    s.t_s
                ),
            );
        }
    }

    /// A key.
    pub fn on_key(&mut self, k: KeyEvent) {
        if k.kind == KeyEventKind::Release {
            return;
        }
        let ctrl = k.modifiers.contains(KeyModifiers::CONTROL);
        match k.code {
            // From any screen, first.
            KeyCode::Char('e') | KeyCode::Char('E') if !ctrl => {
                self.command(ClientCommand::Estop { id: None });
            }
            KeyCode::Char('c') if ctrl => self.quit = true,
            KeyCode::Char('q') | KeyCode::Char('Q') => self.quit = true,
            KeyCode::Char('?') | KeyCode::F(1) => self.help = !self.help,
            KeyCode::Esc if self.help => self.help = false,
            _ if self.help => {}
            KeyCode::Enter => self.enter(),
            KeyCode::Char(' ') => self.command(ClientCommand::Stop { id: None }),
            KeyCode::Char('c') => self.command(ClientCommand::Reset { id: None }),
            KeyCode::Char('r') | KeyCode::Char('R') => {
                let on = self.status.as_ref().is_none_or(|s| s.recording.is_none());
                self.command(ClientCommand::Record { id: None, on });
            }
            KeyCode::Char('p') | KeyCode::Char('P') => {
                self.paused = !self.paused;
                let text = if self.paused {
                    "charts paused (the loop keeps running); p resumes"
                } else {
                    "charts resumed"
                };
                self.note(Level::Info, text.into());
            }
            KeyCode::Char('+') | KeyCode::Char('=') => self.zoom(1),
            KeyCode::Char('-') | KeyCode::Char('_') => self.zoom(-1),
            KeyCode::Left => self.choose(-1),
            KeyCode::Right => self.choose(1),
            _ => {}
        }
    }

    fn enter(&mut self) {
        match self.active_controller() {
            Some(a) if self.hello.is_some() && self.selected != a => {
                let index = u8::try_from(self.selected).unwrap_or(u8::MAX);
                self.command(ClientCommand::Controller { id: None, index });
            }
            _ => self.command(ClientCommand::Enable { id: None }),
        }
    }

    fn zoom(&mut self, dir: i32) {
        let i = WINDOWS_S
            .iter()
            .position(|w| *w >= self.window_s)
            .unwrap_or(WINDOWS_S.len() - 1);
        let j = (i as i32 + dir).clamp(0, WINDOWS_S.len() as i32 - 1) as usize;
        self.window_s = WINDOWS_S[j];
    }

    fn choose(&mut self, dir: i64) {
        let Some(h) = &self.hello else {
            self.note(Level::Warn, "no controllers known yet".into());
            return;
        };
        let n = h.controllers.len() as i64;
        if n == 0 {
            return;
        }
        self.selected = (self.selected as i64 + dir).rem_euclid(n) as usize;
        self.selection_touched = true;
        let c = &h.controllers[self.selected];
        let text = if Some(self.selected) == self.active_controller() {
            format!("controller {}/{n}: {} (in use)", self.selected + 1, c.name)
        } else {
            let when = if self.loop_state().is_some_and(LoopState::at_rest) {
                "Enter switches now (at rest)"
            } else {
                "Enter asks the driver, which switches only at rest: Space stops first"
            };
            format!(
                "controller {}/{n}: {}, Zd/Ks {:.2}: {when}",
                self.selected + 1,
                c.name,
                c.zd_ratio
            )
        };
        self.note(Level::Info, text);
    }

    /// Queues `c` with the next id, unless this dashboard may not send it now (told on
    /// the message line).
    fn command(&mut self, c: ClientCommand) {
        if self.view_only && c.acts() {
            self.note(
                Level::Error,
                format!("read-only (--view): {} not sent", command_name(c)),
            );
            return;
        }
        if self.incompatible.is_some() && c.acts() {
            self.note(
                Level::Error,
                format!(
                    "protocol mismatch with the driver: {} not sent",
                    command_name(c)
                ),
            );
            return;
        }
        if !self.connected() {
            self.note(
                Level::Error,
                format!("not connected to the driver: {} not sent", command_name(c)),
            );
            return;
        }
        let id = self.next_id;
        self.next_id += 1;
        let c = c.with_id(id);
        self.pending.insert(id, c);
        self.outbox
            .push(serde_json::to_string(&c).expect("a command serializes"));
        if matches!(c, ClientCommand::Estop { .. }) {
            let sent = self.last.map_or(f64::NAN, |s| s.t_s);
            self.estop = Some(EstopTiming {
                sent_t_s: sent,
                seen_t_s: None,
            });
            self.note(Level::Warn, format!("E-STOP sent at t={sent:.3}s"));
        } else {
            self.note(Level::Info, format!("sent: {}", command_name(c)));
        }
    }

    /// Shows `text` on the message line and in the log.
    pub fn note(&mut self, level: Level, text: String) {
        self.message = Some(LogLine {
            text: text.clone(),
            level,
        });
        self.log_line(level, text);
    }

    fn log_line(&mut self, level: Level, text: String) {
        if self.log.len() == LOG_LINES {
            self.log.pop_front();
        }
        self.log.push_back(LogLine { text, level });
    }
}

/// A command as the operator's messages name it.
fn command_name(c: ClientCommand) -> String {
    match c {
        ClientCommand::Enable { .. } => "enable".into(),
        ClientCommand::Stop { .. } => "stop".into(),
        ClientCommand::Estop { .. } => "emergency stop".into(),
        ClientCommand::Reset { .. } => "reset".into(),
        ClientCommand::Controller { index, .. } => {
            format!("switch to controller {}", u16::from(index) + 1)
        }
        ClientCommand::Record { on: true, .. } => "recording on".into(),
        ClientCommand::Record { on: false, .. } => "recording off".into(),
        ClientCommand::View { .. } => "view".into(),
        ClientCommand::Status { .. } => "status".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{controller, hello, sample, status};

    fn key(c: KeyCode) -> KeyEvent {
        KeyEvent::new(c, KeyModifiers::NONE)
    }

    fn connected() -> App {
        let mut a = App::new("test", false);
        a.on_client(ClientEvent::Connected);
        a.on_message(hello(
            (0..3)
                .map(|i| controller(&format!("k{i}"), 0.3 * f64::from(i), 0.5, 0.016))
                .collect(),
        ));
        a
    }

    fn sent(a: &mut App) -> Vec<serde_json::Value> {
        a.take_outbox()
            .iter()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    #[test]
    fn enter_enables_or_switches_to_the_chosen_controller() {
        let mut a = connected();
        a.on_message(ServerMessage::Samples {
            samples: vec![sample(0.1, LoopState::Idle, 0x40)],
        });
        a.on_key(key(KeyCode::Enter));
        let s = sent(&mut a);
        assert_eq!(s[0]["cmd"], "enable");
        a.on_key(key(KeyCode::Right));
        a.on_key(key(KeyCode::Right));
        assert_eq!(a.selected, 2);
        assert!(
            a.message
                .as_ref()
                .unwrap()
                .text
                .contains("Enter switches now")
        );
        a.on_key(key(KeyCode::Enter));
        let s = sent(&mut a);
        assert_eq!(
            (s[0]["cmd"].as_str(), s[0]["index"].as_u64()),
            (Some("controller"), Some(2))
        );
        // Refused: the dashboard says why and what to do.
        let id = s[0]["id"].as_u64();
        a.on_message(ServerMessage::Reply {
            id,
            ok: false,
            error: Some("switching only at rest".into()),
            read_cycle: Some(10),
            done_cycle: Some(11),
        });
        let m = a.message.clone().unwrap();
        assert_eq!(m.level, Level::Error);
        assert!(
            m.text
                .contains("refused by the driver: switching only at rest")
                && m.text.contains("Space"),
            "{}",
            m.text
        );
        // Wrapping selection.
        a.on_key(key(KeyCode::Right));
        assert_eq!(a.selected, 0);
        a.on_key(key(KeyCode::Left));
        assert_eq!(a.selected, 2);
    }

    #[test]
    fn estop_goes_out_from_the_help_screen_and_is_timed_in_loop_time() {
        let mut a = connected();
        a.on_message(ServerMessage::Samples {
            samples: vec![sample(5.0, LoopState::Running, 0x0237)],
        });
        a.on_key(key(KeyCode::Char('?')));
        assert!(a.help);
        a.on_key(key(KeyCode::Char(' ')));
        assert!(a.take_outbox().is_empty(), "help swallows other keys");
        a.on_key(key(KeyCode::Char('e')));
        let s = sent(&mut a);
        assert_eq!(s[0]["cmd"], "estop");
        assert_eq!(a.drive_state().as_deref(), Some("operation enabled"));
        a.on_message(ServerMessage::Samples {
            samples: vec![
                sample(5.001, LoopState::QuickStop, 0x0237),
                sample(5.004, LoopState::QuickStop, 0x0217),
            ],
        });
        assert_eq!(a.drive_state().as_deref(), Some("quick stop active"));
        assert_eq!(a.loop_state(), Some(LoopState::QuickStop));
        let e = a.estop.unwrap();
        assert_eq!((e.sent_t_s, e.seen_t_s), (5.0, Some(5.004)));
        assert!(
            a.message
                .as_ref()
                .unwrap()
                .text
                .contains("4 ms of loop time")
        );
    }

    #[test]
    fn view_mode_and_disconnection_refuse_locally() {
        let mut a = App::new("sock", true);
        a.on_client(ClientEvent::Connected);
        for c in [
            KeyCode::Enter,
            KeyCode::Char(' '),
            KeyCode::Char('e'),
            KeyCode::Char('r'),
            KeyCode::Char('c'),
        ] {
            a.on_key(key(c));
            let m = a.message.clone().unwrap();
            assert!(m.text.starts_with("read-only (--view)"), "{}", m.text);
        }
        assert!(a.take_outbox().is_empty());
        let mut a = connected();
        a.on_client(ClientEvent::Disconnected {
            reason: "connection refused".into(),
            attempt: 1,
        });
        assert_eq!(a.loop_state(), None);
        a.on_key(key(KeyCode::Char('e')));
        assert!(a.take_outbox().is_empty());
        assert!(a.message.unwrap().text.contains("not connected"));
    }

    #[test]
    fn an_untrusted_server_is_named_once_on_the_message_line_and_not_commanded() {
        let mut a = App::new("/tmp/x.sock", false);
        let why = "refusing to command the server of /tmp/x.sock: it runs as uid 1003";
        for attempt in 1..=3 {
            a.on_client(ClientEvent::Untrusted {
                reason: why.into(),
                attempt,
            });
        }
        assert_eq!(a.message.as_ref().map(|m| m.text.as_str()), Some(why));
        assert_eq!(
            a.log.iter().filter(|l| l.text == why).count(),
            1,
            "said once"
        );
        assert!(!a.connected());
        a.on_key(key(KeyCode::Char('e')));
        assert!(a.take_outbox().is_empty());
    }

    #[test]
    fn keys_for_window_pause_and_quit() {
        let mut a = connected();
        a.on_key(key(KeyCode::Char('+')));
        assert_eq!(a.window_s, 20.0);
        for _ in 0..10 {
            a.on_key(key(KeyCode::Char('-')));
        }
        assert_eq!(a.window_s, 1.0);
        a.on_key(key(KeyCode::Char('p')));
        a.on_message(ServerMessage::Samples {
            samples: vec![sample(1.0, LoopState::Idle, 0x40)],
        });
        assert!(
            a.history.is_empty() && a.last.is_some(),
            "paused charts, live state"
        );
        a.on_key(key(KeyCode::Char('p')));
        a.on_message(ServerMessage::Samples {
            samples: vec![sample(1.001, LoopState::Idle, 0x40)],
        });
        assert_eq!(a.history.len(), 1);
        a.on_key(key(KeyCode::Char('r')));
        assert_eq!(sent(&mut a)[0]["on"], true);
        assert!(!a.should_quit());
        a.on_key(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL));
        assert!(a.should_quit());
    }

    #[test]
    fn faults_come_from_events_and_status() {
        let mut a = connected();
        a.on_message(ServerMessage::Event {
            event: Event::Fault {
                cycle: 10,
                cause: sea_driver::telemetry::FaultCause::HeartbeatTimeout { node: 2 },
            },
            text: "t=0.010s FAULT: heartbeat of node 2 timed out; motor stopped".into(),
        });
        assert_eq!(a.faults.len(), 1);
        let mut st = status(
            LoopState::Fault,
            "fault",
            vec!["t=0.010s FAULT: heartbeat of node 2 timed out; motor stopped".into()],
        );
        st.controller = 1;
        a.on_message(ServerMessage::Status(Box::new(st)));
        assert_eq!(a.faults.len(), 1);
        assert_eq!(a.selected, 1, "selection follows the controller in use");
        assert_eq!(a.log.back().unwrap().level, Level::Error);
    }

    #[test]
    fn an_unreadable_driver_is_one_line_until_the_next_connection() {
        let mut a = connected();
        let before = a.log.len();
        let why = "cannot read the driver's `samples` message: missing field `tau_h`";
        for _ in 0..50 {
            a.on_client(ClientEvent::Malformed(why.into()));
        }
        assert_eq!(a.log.len(), before + 1, "logged once");
        a.note(Level::Info, "sent: stop".into());
        assert_eq!(a.protocol_problem().as_deref(), Some(why), "still shown");
        a.on_client(ClientEvent::Connected);
        assert_eq!(a.protocol_problem(), None);
    }
}
