//! Several clients at once, slow, stalled, flooding and well-behaved, on real socket
//! pairs against a fake loop acting on the e-stop line as the loop does: every e-stop
//! is executed, a stalled client's while it still reads nothing, within one loop cycle
//! of being read; a client's answer is its reply, or a `bye` (or, its socket full, the
//! close) for not reading its replies, never silence. Apart from `props` (4 cases, not
//! scaled by `PROPTEST_CASES`): its cases take seconds to minutes.

use std::sync::Arc;
use std::time::Duration;

use proptest::prelude::*;
use proptest::test_runner::TestCaseError;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::UnixStream;
use tokio::sync::{broadcast, mpsc};

use super::CommandRequest;
use super::connection::client;
use super::props::{config, fake_loop, fake_service, shared};
use crate::control_loop::{EstopLine, LoopCounters};
use crate::protocol::ServerMessage;

/// How a client of the adversarial case behaves.
#[derive(Debug, Clone, Copy)]
enum Behaviour {
    /// Reads everything.
    Good,
    /// Reads nothing until its e-stop has been executed.
    Stalled,
    /// Reads a few bytes now and then.
    Slow,
    /// Sends status, enable and garbage without pause, reading what has come.
    Flooding,
}

fn behaviour() -> impl Strategy<Value = Behaviour> {
    prop_oneof![
        Just(Behaviour::Good),
        Just(Behaviour::Stalled),
        Just(Behaviour::Slow),
        Just(Behaviour::Flooding),
    ]
}

/// A reply's (read_cycle, done_cycle), if it came.
#[derive(Debug)]
enum Cycles {
    /// The reply came: (read_cycle, done_cycle).
    Reply(Option<u64>, Option<u64>),
    /// The driver closed the connection first, saying why (a client that did not keep
    /// up with its replies): told, not lost.
    Bye(String),
    /// The driver closed the connection with the bye still unwritten (a client whose
    /// socket was full when it was closed for its unread replies).
    Closed,
    /// Neither: the connection went quiet.
    Nothing,
}

/// Reads `r` until the reply with `id` comes, or a `bye`.
async fn reply_cycles(
    r: &mut tokio::io::Lines<BufReader<tokio::net::unix::OwnedReadHalf>>,
    id: u64,
) -> Cycles {
    loop {
        let l = match tokio::time::timeout(Duration::from_secs(20), r.next_line()).await {
            Ok(Ok(Some(l))) => l,
            Ok(_) => return Cycles::Closed,
            Err(_) => return Cycles::Nothing,
        };
        match serde_json::from_str(&l) {
            Ok(ServerMessage::Reply {
                id: Some(i),
                read_cycle,
                done_cycle,
                ..
            }) if i == id => return Cycles::Reply(read_cycle, done_cycle),
            Ok(ServerMessage::Bye { reason }) => return Cycles::Bye(reason),
            _ => {}
        }
    }
}

/// One case: the clients connect, behave, and each sends an e-stop after `delays_ms`;
/// telemetry lines of 2 kB go out every millisecond (a client that reads nothing has a
/// full socket within a fraction of a second), and the service answers its commands
/// 0.2 ms late each, one after the other (a flood queues up). Returns, per client,
/// whether its e-stop was executed while it still read nothing (for the stalled ones;
/// true for the others), and read/done cycles.
fn adversarial(clients: Vec<(Behaviour, u64)>) -> Vec<(bool, Cycles)> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap_or_else(|e| panic!("runtime: {e}"));
    rt.block_on(async move {
        let (telemetry, _) = broadcast::channel::<Arc<String>>(256);
        let (commands, service) = mpsc::channel::<CommandRequest>(64);
        let counters = Arc::new(LoopCounters::default());
        let lp = fake_loop(counters.clone());
        let svc = fake_service(service, Duration::from_micros(200));
        let shared = shared(commands, &counters);
        let big = Arc::new(format!(
            r#"{{"type":"status","pad":"{}"}}"#,
            "x".repeat(2000)
        ));
        let out = telemetry.clone();
        let spam = tokio::spawn(async move {
            loop {
                let _ = out.send(big.clone());
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        });
        let mut tasks = Vec::new();
        for (i, (b, delay_ms)) in clients.into_iter().enumerate() {
            let (ours, theirs) = UnixStream::pair().unwrap_or_else(|e| panic!("pair: {e}"));
            tokio::spawn(client(theirs, telemetry.subscribe(), shared.clone()));
            let counters = counters.clone();
            tasks.push(tokio::spawn(async move {
                let (r, mut w) = ours.into_split();
                let mut lines = BufReader::with_capacity(1 << 16, r).lines();
                let id = 1000 + i as u64;
                let _ = w.write_all(b"{\"cmd\":\"status\"}\n").await;
                let until = tokio::time::Instant::now() + Duration::from_millis(delay_ms);
                // Behave until the e-stop is due.
                while tokio::time::Instant::now() < until {
                    match b {
                        Behaviour::Good => {
                            let _ =
                                tokio::time::timeout(Duration::from_millis(5), lines.next_line())
                                    .await;
                        }
                        Behaviour::Stalled => tokio::time::sleep(Duration::from_millis(5)).await,
                        Behaviour::Slow => {
                            let mut byte = [0u8; 3];
                            let _ = tokio::time::timeout(
                                Duration::from_millis(5),
                                lines.get_mut().read(&mut byte),
                            )
                            .await;
                            tokio::time::sleep(Duration::from_millis(5)).await;
                        }
                        Behaviour::Flooding => {
                            let _ = w
                                .write_all(
                                    b"{\"cmd\":\"status\"}\n{\"cmd\":\"enable\"}\nnonsense\n",
                                )
                                .await;
                            // Reads what has come (a client that does not is closed
                            // for its unread replies, with a bye).
                            while let Ok(Ok(Some(_))) =
                                tokio::time::timeout(Duration::from_millis(1), lines.next_line())
                                    .await
                            {}
                        }
                    }
                }
                let before = EstopLine::new(counters.clone()).acted_on();
                let _ = w
                    .write_all(format!("{{\"cmd\":\"estop\",\"id\":{id}}}\n").as_bytes())
                    .await;
                // Executed while a stalled client still reads nothing: the count passes
                // what it was before this client's e-stop.
                let mut executed = true;
                if matches!(b, Behaviour::Stalled) {
                    let give_up = tokio::time::Instant::now() + Duration::from_secs(20);
                    executed = false;
                    while tokio::time::Instant::now() < give_up {
                        if EstopLine::new(counters.clone()).acted_on() > before {
                            executed = true;
                            break;
                        }
                        tokio::time::sleep(Duration::from_millis(1)).await;
                    }
                }
                (executed, reply_cycles(&mut lines, id).await)
            }));
        }
        let mut results = Vec::new();
        for t in tasks {
            results.push(t.await.unwrap_or((false, Cycles::Nothing)));
        }
        spam.abort();
        lp.abort();
        drop(shared);
        svc.abort();
        results
    })
}

proptest! {
    #![proptest_config(proptest::test_runner::Config { cases: 4, ..config(4, u32::MAX) })]

    /// Slow, stalled, flooding and well-behaved clients at once: every e-stop is
    /// executed (a stalled client's while it still reads nothing), and within one loop
    /// cycle of being read.
    #[test]
    fn no_client_delays_an_e_stop(
        clients in prop::collection::vec((behaviour(), 0u64..400), 1..6),
    ) {
        for (i, (executed, cycles)) in adversarial(clients.clone()).into_iter().enumerate() {
            prop_assert!(executed, "client {} ({:?}): its e-stop was not executed while it read nothing", i, clients[i]);
            match cycles {
                Cycles::Reply(Some(read), Some(done)) => prop_assert!(
                    done <= read + 1,
                    "client {} ({:?}): read at cycle {}, executed at {}", i, clients[i], read, done
                ),
                // Closed for its unread replies before its e-stop's: told, with the reason.
                Cycles::Bye(reason) => prop_assert!(reason.contains("faster than it read"), "client {}: {}", i, reason),
                // The same, its socket too full for the bye: only one that reads little.
                Cycles::Closed if matches!(clients[i].0, Behaviour::Flooding | Behaviour::Slow) => {}
                other => return Err(TestCaseError::fail(format!("client {i} ({:?}): {other:?}", clients[i]))),
            }
        }
    }
}
