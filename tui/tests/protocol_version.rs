//! The dashboard against a fake driver that speaks another protocol version: it says
//! so on the message line and sends none of the operator's commands, where the same
//! keys against a driver of its own version reach the socket.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::sync::mpsc;
use std::time::Duration;

use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use sea_driver::protocol::{ClientCommand, Hello, PROTOCOL_VERSION, ServerMessage};
use sea_tui::app::App;
use sea_tui::client::{Client, ClientEvent};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::UnixListener;

/// The keys that act on the driver: enable, stop, emergency stop, reset, recording,
/// and a controller switch.
const ACTING_KEYS: [KeyCode; 7] = [
    KeyCode::Enter,
    KeyCode::Char(' '),
    KeyCode::Char('e'),
    KeyCode::Char('c'),
    KeyCode::Char('r'),
    KeyCode::Right,
    KeyCode::Enter,
];

/// What the operator saw and what the driver received.
struct Outcome {
    screen: String,
    app: App,
    received: Vec<String>,
    decoded_after_hello: usize,
}

/// Runs the client and the dashboard against a fake driver whose hello says
/// `version`, presses every acting key, and collects every line the driver got until
/// the dashboard hangs up.
fn against_a_driver_of(version: u32) -> Outcome {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let dir =
        std::env::temp_dir().join(format!("sea-tui-version-{}-{version}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("d.sock");
    let _ = std::fs::remove_file(&path);
    let hello = serde_json::to_string(&ServerMessage::Hello(Hello {
        version,
        rate_hz: 1000.0,
        ks_nm_per_rad: 0.0484,
        omega_max_rad_s: 44.0,
        controllers: Vec::new(),
        lockstep: true,
    }))
    .unwrap();
    let reply = serde_json::to_string(&ServerMessage::Lagged { messages: 3 }).unwrap();
    let listener = rt.block_on(async { UnixListener::bind(&path) }).unwrap();
    let driver = rt.spawn(async move {
        let (s, _) = listener.accept().await.unwrap();
        let (r, mut w) = s.into_split();
        w.write_all(format!("{hello}\n{reply}\n").as_bytes())
            .await
            .unwrap();
        // Every line until the dashboard hangs up (its queued lines come first).
        let mut r = BufReader::new(r).lines();
        let mut got = Vec::new();
        while let Some(l) = r.next_line().await.unwrap() {
            got.push(l);
        }
        got
    });

    let (tx, rx) = mpsc::sync_channel(sea_tui::client::EVENT_QUEUE);
    let client = Client::spawn(rt.handle(), path.clone(), false, tx);
    let mut app = App::new("fake driver", false);
    let next = || {
        rx.recv_timeout(Duration::from_secs(5))
            .expect("the client went quiet")
    };
    // Up to the client's verdict on the hello, and for a driver of this version the
    // line after it.
    loop {
        let ev = next();
        let done = matches!(
            ev,
            ClientEvent::Incompatible { .. } | ClientEvent::Message(ServerMessage::Lagged { .. })
        );
        app.on_client(ev);
        if done {
            break;
        }
    }
    for k in ACTING_KEYS {
        app.on_key(KeyEvent::new(k, KeyModifiers::NONE));
        for line in app.take_outbox() {
            client.send(line);
        }
    }
    drop(client);
    let received = rt.block_on(driver).unwrap();
    let mut decoded_after_hello = 0;
    while let Ok(ev) = rx.try_recv() {
        decoded_after_hello += usize::from(matches!(ev, ClientEvent::Message(_)));
        app.on_client(ev);
    }
    let mut t = Terminal::new(TestBackend::new(120, 36)).unwrap();
    t.draw(|f| sea_tui::ui::render(f, &app)).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    Outcome {
        screen: t.backend().to_string(),
        app,
        received,
        decoded_after_hello,
    }
}

#[test]
fn another_protocol_version_is_shown_and_no_command_is_sent() {
    let theirs = PROTOCOL_VERSION + 1;
    let o = against_a_driver_of(theirs);
    let line = format!(
        "driver speaks protocol {theirs}, this sea-tui speaks {PROTOCOL_VERSION}: upgrade the older one; commands are disabled"
    );
    assert!(o.screen.contains(&line), "missing `{line}`:\n{}", o.screen);
    assert!(
        !o.screen.contains("enable/switch"),
        "refused keys not offered"
    );
    assert_eq!(o.app.incompatible, Some(theirs));
    assert!(
        o.received.is_empty(),
        "sent to the driver: {:?}",
        o.received
    );
    assert!(
        o.app
            .log
            .iter()
            .any(|l| l.text == "protocol mismatch with the driver: emergency stop not sent"),
        "{:?}",
        o.app.log
    );
    assert!(
        o.app.hello.is_none(),
        "its hello is not read as this protocol's"
    );
    assert_eq!(o.decoded_after_hello, 0, "nothing after it is decoded");
}

#[test]
fn the_same_keys_reach_a_driver_of_this_version() {
    let o = against_a_driver_of(PROTOCOL_VERSION);
    assert!(!o.screen.contains("speaks protocol"), "{}", o.screen);
    assert!(o.screen.contains("enable/switch"), "{}", o.screen);
    let sent: Vec<ClientCommand> = o
        .received
        .iter()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect();
    assert!(
        sent.iter()
            .any(|c| matches!(c, ClientCommand::Estop { .. })),
        "{:?}",
        o.received
    );
    // The client's own first line after the hello, then the operator's commands.
    assert!(
        matches!(sent.first(), Some(ClientCommand::Status { .. })),
        "{:?}",
        o.received
    );
    assert!(
        sent[1..].iter().all(ClientCommand::acts) && sent.len() >= 6,
        "{:?}",
        o.received
    );
    assert!(o.app.hello.is_some());
}
