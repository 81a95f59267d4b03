//! End to end: the real `sea-tui --demo` in a tmux session. Two captures a second apart
//! show the labels and changing values; Enter enables; `e` puts the drive in quick stop
//! within 100 ms of the dashboard's own (the driver's loop) time; `q` gives the shell
//! back. `.ci/run` installs tmux: without it this test fails, by design.

use std::process::{Command, Output};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_sea-tui");
const PROMPT: &str = "tmux-test$";

/// The tests run one at a time: each runs a demo driver paced at 1 kHz, and the host
/// is shared.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

struct Tmux {
    server: String,
}

impl Tmux {
    fn run(&self, args: &[&str]) -> Output {
        Command::new("tmux")
            .arg("-L")
            .arg(&self.server)
            .args(args)
            .output()
            .expect("tmux is not installed: .ci/run must install it (apt-get install tmux)")
    }

    fn capture(&self) -> String {
        let o = self.run(&["capture-pane", "-p", "-t", "t"]);
        assert!(
            o.status.success(),
            "capture-pane: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8_lossy(&o.stdout).into_owned()
    }

    fn keys(&self, keys: &[&str]) {
        let mut args = vec!["send-keys", "-t", "t"];
        args.extend_from_slice(keys);
        let o = self.run(&args);
        assert!(
            o.status.success(),
            "send-keys: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }

    /// Polls the pane every 5 ms until `pred` holds; the pane and the wall time taken.
    fn wait_for(
        &self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&str) -> bool,
    ) -> (String, Duration) {
        let t0 = Instant::now();
        loop {
            let p = self.capture();
            if pred(&p) {
                return (p, t0.elapsed());
            }
            assert!(
                t0.elapsed() < timeout,
                "timed out waiting for {what}; the pane:\n{p}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.run(&["kill-server"]);
    }
}

/// The number after `prefix` in the pane (`t=12.345s` -> 12.345).
fn number_after(pane: &str, prefix: &str) -> Option<f64> {
    let i = pane.find(prefix)? + prefix.len();
    let s: String = pane[i..]
        .chars()
        .take_while(|c| c.is_ascii_digit() || matches!(c, '.' | '-' | '+' | 'e'))
        .collect();
    s.trim_end_matches('e').parse().ok()
}

/// The chart titles' current values, e.g. the text after ` tau_h ` up to the next space.
fn chart_values(pane: &str) -> Vec<String> {
    [" tau_h ", " e ", " omega_d ", " phi_h "]
        .iter()
        .map(|k| {
            pane.find(k)
                .map(|i| {
                    pane[i + k.len()..]
                        .split_whitespace()
                        .next()
                        .unwrap_or("")
                        .to_string()
                })
                .unwrap_or_default()
        })
        .collect()
}

#[test]
fn demo_in_tmux_shows_live_values_estops_within_100ms_and_quits() {
    let _one = serial();
    let tmux = Tmux {
        server: format!("sea-tui-test-{}", std::process::id()),
    };
    new_shell(
        &tmux,
        &["new-session", "-d", "-s", "t", "-x", "140", "-y", "45"],
    );
    tmux.wait_for("the shell prompt", Duration::from_secs(10), |p| {
        p.contains(PROMPT)
    });
    tmux.keys(&[&format!("{BIN} --demo"), "Enter"]);

    // Connected, streaming: the drive waits for the operator. The nodes' first
    // heartbeats come some 100 ms of loop time after the dashboard connects.
    let (first, _) = tmux.wait_for("the live dashboard", Duration::from_secs(60), |p| {
        p.contains("● live")
            && p.contains("switch on disabled")
            && p.contains("IDLE")
            && p.contains("n2 encoder Operational")
    });
    for label in [
        "sea-tui",
        "tau_h",
        "tau_d",
        "[Nm]",
        " e ",
        "omega_d",
        "[rad/s]",
        "sat ±44",
        "phi_h",
        "[rad]",
        "CiA 402",
        "n1 drive",
        "n2 encoder",
        "Operational",
        "Controller 1/5",
        "tuned order:3",
        "passive@1000Hz yes",
        "Loop",
        "bus 47.5%",
        "Table 2",
        "Recording",
        "Faults (0)",
        "E-STOP",
    ] {
        assert!(first.contains(label), "missing `{label}`:\n{first}");
    }
    let t_a = number_after(&first, "t=").expect("loop time shown");
    std::thread::sleep(Duration::from_secs(1));
    let second = tmux.capture();
    let t_b = number_after(&second, "t=").expect("loop time shown");
    assert!(
        t_b > t_a + 0.3,
        "the loop time shown did not advance: {t_a} -> {t_b}"
    );

    // Enable: the chirp runs, the values change.
    tmux.keys(&["Enter"]);
    let (running, _) = tmux.wait_for("running", Duration::from_secs(20), |p| {
        p.contains("RUNNING") && p.contains("operation enabled")
    });
    std::thread::sleep(Duration::from_millis(1000));
    let later = tmux.capture();
    let (va, vb) = (chart_values(&running), chart_values(&later));
    assert!(
        va.iter().all(|v| !v.is_empty() && v != "–"),
        "values shown: {va:?}\n{running}"
    );
    assert_ne!(
        va, vb,
        "the chart values did not change in 1 s:\n{running}\n{later}"
    );
    assert!(
        later.contains("Faults (0)"),
        "a fault while running:\n{later}"
    );
    let peak = number_after(&later, "max|e| ").expect("max |e| shown");
    assert!(peak > 0.0, "Table 2 running: {later}");

    // Emergency stop.
    tmux.keys(&["e"]);
    // The drive ramps in Quick stop active, then goes to Switch on disabled by itself
    // once at rest (quick stop option 0x605A = 2, written at start-up): the pane may show
    // either.
    let (stopped, wall) = tmux.wait_for("quick stop", Duration::from_secs(10), |p| {
        (p.contains("quick stop active") || p.contains("switch on disabled"))
            && p.contains("QUICK STOP")
    });
    eprintln!("e-stop shown on the pane {wall:?} (wall clock) after the key");
    assert!(stopped.contains("E-STOP sent at t="), "{stopped}");
    let (stopped, _) = tmux.wait_for("the e-stop timing", Duration::from_secs(5), |p| {
        p.contains("ms of loop time after the key")
    });
    let sent = number_after(&stopped, "E-STOP sent at t=").expect("e-stop send time shown");
    let seen = number_after(&stopped, "drive in quick stop at t=").expect("quick stop time shown");
    let ms = (seen - sent) * 1e3;
    eprintln!("quick stop {ms:.1} ms of loop time after the key (sent t={sent}, seen t={seen})");
    assert!(
        (0.0..=100.0).contains(&ms),
        "quick stop after {ms} ms of loop time:\n{stopped}"
    );

    // Quit: the shell is back, the dashboard's screen gone.
    tmux.keys(&["q"]);
    let (back, _) = tmux.wait_for("the shell back", Duration::from_secs(20), |p| {
        !p.contains("tau_h") && p.lines().filter(|l| l.contains(PROMPT)).count() >= 2
    });
    let o = tmux.run(&[
        "display-message",
        "-p",
        "-t",
        "t",
        "#{pane_current_command}",
    ]);
    let cmd = String::from_utf8_lossy(&o.stdout).trim().to_string();
    assert_eq!(cmd, "bash", "the dashboard is still running:\n{back}");
    assert!(!back.contains("panicked"), "{back}");
}

/// The pid of the `sea-tui` the pane's shell runs.
fn dashboard_pid(tmux: &Tmux) -> u32 {
    let o = tmux.run(&["display-message", "-p", "-t", "t", "#{pane_pid}"]);
    let shell = String::from_utf8_lossy(&o.stdout).trim().to_string();
    let o = Command::new("pgrep")
        .args(["-P", &shell, "-x", "sea-tui"])
        .output()
        .expect("pgrep");
    String::from_utf8_lossy(&o.stdout)
        .trim()
        .parse()
        .unwrap_or_else(|_| panic!("no sea-tui under the pane's shell {shell}"))
}

/// A tmux session `t` running a plain shell with the prompt [`PROMPT`].
fn new_shell(tmux: &Tmux, args: &[&str]) {
    let v = Command::new("tmux").arg("-V").output();
    assert!(
        v.as_ref().is_ok_and(|o| o.status.success()),
        "tmux is not installed: .ci/run must install it (apt-get install tmux): {v:?}"
    );
    let shell = format!(
        "env -i PATH=/usr/bin:/bin TERM=xterm-256color PS1='{PROMPT} ' bash --norc --noprofile"
    );
    let mut a = args.to_vec();
    a.push(&shell);
    let o = tmux.run(&a);
    assert!(
        o.status.success(),
        "tmux {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A driver that goes away shows "DISCONNECTED" and is found again when it comes back;
/// a `--view` dashboard refuses keys that act; SIGTERM restores the terminal.
#[test]
fn disconnection_retry_view_mode_and_sigterm() {
    let _one = serial();
    let tmux = Tmux {
        server: format!("sea-tui-test2-{}", std::process::id()),
    };
    let dir = std::env::temp_dir().join(format!("sea-tui-tmux2-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let sock = dir.join("d.sock");
    let sock_s = sock.display().to_string();
    let start_driver = || {
        Command::new(BIN)
            .args(["--demo", "--headless", "--socket", &sock_s])
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("the headless demo")
    };
    let stop_driver = |mut d: std::process::Child| {
        let _ = Command::new("kill")
            .args(["-TERM", &d.id().to_string()])
            .status();
        let _ = d.wait();
    };
    let driver = start_driver();
    new_shell(
        &tmux,
        &["new-session", "-d", "-s", "t", "-x", "100", "-y", "30"],
    );
    tmux.wait_for("the shell prompt", Duration::from_secs(10), |p| {
        p.contains(PROMPT)
    });
    tmux.keys(&[&format!("{BIN} --view --socket {sock_s}"), "Enter"]);
    tmux.wait_for("the live dashboard", Duration::from_secs(60), |p| {
        p.contains("● live") && p.contains(" view") && p.contains("IDLE")
    });
    // View mode: the driver was told first, and keys that act are refused here.
    tmux.wait_for("the view reply", Duration::from_secs(10), |p| {
        p.contains("view mode: the driver refuses")
    });
    tmux.keys(&["Enter"]);
    tmux.wait_for("the local refusal", Duration::from_secs(10), |p| {
        p.contains("read-only (--view): enable not sent")
    });

    // The driver goes away, and comes back.
    stop_driver(driver);
    tmux.wait_for("disconnected", Duration::from_secs(20), |p| {
        p.contains("DISCONNECTED") && p.contains("retrying")
    });
    let driver = start_driver();
    tmux.wait_for("live again", Duration::from_secs(60), |p| {
        p.contains("● live") && !p.contains("DISCONNECTED from")
    });

    // SIGTERM: the dashboard quits and the terminal is restored.
    let pid = dashboard_pid(&tmux);
    let _ = Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status();
    let (back, _) = tmux.wait_for("the shell back", Duration::from_secs(20), |p| {
        !p.contains("tau_h") && p.lines().filter(|l| l.contains(PROMPT)).count() >= 2
    });
    assert!(!back.contains("panicked"), "{back}");
    // A restored terminal echoes and takes a line: the shell runs what is typed.
    tmux.keys(&["echo restored-$((6*7))", "Enter"]);
    tmux.wait_for("the shell working", Duration::from_secs(10), |p| {
        p.contains("restored-42")
    });

    // The terminal hangs up (the pane is closed): the dashboard ends, the driver runs on.
    tmux.keys(&[&format!("{BIN} --socket {sock_s}"), "Enter"]);
    tmux.wait_for("the dashboard again", Duration::from_secs(60), |p| {
        p.contains("● live")
    });
    let pid = dashboard_pid(&tmux);
    let _ = tmux.run(&["kill-session", "-t", "t"]);
    let t0 = Instant::now();
    while std::path::Path::new(&format!("/proc/{pid}")).exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the dashboard {pid} outlived its terminal"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut driver = driver;
    assert!(
        driver.try_wait().unwrap().is_none(),
        "quitting the dashboards stopped the driver"
    );
    std::os::unix::net::UnixStream::connect(&sock).expect("the driver still serves");
    stop_driver(driver);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn parses_pane_numbers() {
    assert_eq!(number_after("x t=12.345s y", "t="), Some(12.345));
    assert_eq!(number_after("max|e| 0.00770 Nm", "max|e| "), Some(0.0077));
    assert_eq!(number_after("nothing", "t="), None);
    assert_eq!(
        chart_values(" tau_h +0.0123 tau_d -0.1 [Nm]\n e +1.2e-4 [Nm]\n omega_d +3.0\n phi_h +0.5"),
        ["+0.0123", "+1.2e-4", "+3.0", "+0.5"]
    );
}
