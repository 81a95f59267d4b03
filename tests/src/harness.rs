//! A control loop and a simulator wired together on the in-memory bus, driven command by
//! command from a test: what an operator does at the rig, with the simulator's fault
//! injection at hand. The loop runs on its own thread exactly as in the driver.

use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rtrb::{Consumer, Producer};
use sea_canopen::bus::{Bus, MemoryBus, MemoryEndpoint};
use sea_driver::bringup::{BringUpOptions, bring_up};
use sea_driver::control_loop::{
    ControlLoop, LoopChannels, LoopLaw, LoopOptions, RingCapacity, ServiceChannels,
};
use sea_driver::controller_check::{Allow, CheckedController, load_checked};
use sea_driver::telemetry::{Event, LoopCommand, Sample};
use sea_rig::Rig;
use vcan_sim::{SimConfig, SimHandle, SimSummary, SimThread, Simulator};

/// `rig` with heartbeats supervised with 3 s of patience (30 periods): a loaded host
/// stalls threads for hundreds of ms, which the default 300 ms would call a lost node.
pub fn patient(rig: Rig) -> Rig {
    Rig {
        heartbeat_timeout_periods: 30,
        ..rig
    }
}

/// A shipped controller (`controllers/NAME`), checked for `rig`: it must pass the whole
/// check, the plant family included.
pub fn shipped(name: &str, rig: &Rig) -> CheckedController {
    load_checked(&controller_path(name), rig, Allow::default())
        .expect("a shipped controller passes its checks")
}

/// One of the paper's printed controllers (`controllers/paper-*.toml`), checked for `rig`
/// as a study: the paper's H-infinity designs fail on plants of the rig profile's family
/// (`--allow-nonrobust`); the nominal checks still hold.
pub fn paper(name: &str, rig: &Rig) -> CheckedController {
    let allow = Allow {
        nonpassive: false,
        nonrobust: true,
    };
    load_checked(&controller_path(name), rig, allow)
        .expect("the paper's controller passes the nominal checks")
}

fn controller_path(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../controllers")
        .join(name)
}

/// The paper's printed 0.6 Ks controller as the loop's only law.
pub fn paper_law(rig: &Rig) -> Vec<LoopLaw> {
    let k = paper("paper-hinf-0.6.toml", rig);
    vec![LoopLaw {
        law: k.law,
        zd_ratio: k.controller.zd_ratio,
    }]
}

/// How long a wait may take before the test fails.
const PATIENCE: Duration = Duration::from_secs(20);

/// A running loop + simulator pair.
#[derive(Debug)]
pub struct Session {
    samples: Consumer<Sample>,
    events: Consumer<Event>,
    commands: Producer<LoopCommand>,
    /// Every event so far.
    pub seen: Vec<Event>,
    /// The latest sample.
    pub last: Option<Sample>,
    /// The simulator's fault injection.
    pub sim: SimHandle,
    sim_thread: Option<SimThread>,
    control: Option<JoinHandle<()>>,
}

impl Session {
    /// Starts the simulator and brings the bus up, then runs the loop with `laws`. The
    /// loop's bus can be wrapped (`wrap`), to inject what the simulator cannot send.
    pub fn start<B, F>(
        rig: Rig,
        sim: SimConfig,
        opts: LoopOptions,
        laws: Vec<LoopLaw>,
        wrap: F,
    ) -> Self
    where
        B: Bus + 'static,
        F: FnOnce(MemoryEndpoint) -> B + Send + 'static,
    {
        let (driver_bus, sim_bus) = MemoryBus::pair();
        let sim = Simulator::new(
            Box::new(sim_bus),
            SimConfig {
                rig: rig.clone(),
                ..sim
            },
        )
        .expect("valid simulator options");
        let handle = sim.handle();
        let sim_thread = SimThread::spawn(sim, "vcan-sim").expect("simulator thread");
        let (ch, ends) = LoopChannels::new(RingCapacity {
            commands: 64,
            ..RingCapacity::default()
        });
        let ServiceChannels {
            samples,
            events,
            commands,
            ..
        } = ends;
        let control = std::thread::spawn(move || {
            let mut bus = driver_bus;
            let bu = BringUpOptions {
                lockstep: opts.lockstep,
                ..BringUpOptions::default()
            };
            bring_up(&mut bus, &rig, &bu, &mut |_| {}, &mut |_| {}).expect("bring-up");
            let mut lp = ControlLoop::new(wrap(bus), rig, opts, laws, ch);
            lp.run();
        });
        Self {
            samples,
            events,
            commands,
            seen: Vec::new(),
            last: None,
            sim: handle,
            sim_thread: Some(sim_thread),
            control: Some(control),
        }
    }

    /// Takes the samples and events the loop has published so far.
    pub fn drain(&mut self) {
        while let Ok(s) = self.samples.pop() {
            self.last = Some(s);
        }
        while let Ok(e) = self.events.pop() {
            self.seen.push(e);
        }
    }

    /// Sends `cmd`; returns the loop's verdict (`None`: accepted, else why refused).
    pub fn command(&mut self, cmd: LoopCommand) -> Option<&'static str> {
        self.drain();
        let before = self.seen.len();
        self.push(cmd);
        self.answer(cmd, before)
    }

    /// Queues `cmd` without waiting for the loop (it takes it at its next cycle).
    pub fn push(&mut self, cmd: LoopCommand) {
        self.commands.push(cmd).expect("command ring has room");
    }

    /// Waits for the loop's verdict on `cmd` among the events after the first `before`.
    pub fn answer(&mut self, cmd: LoopCommand, before: usize) -> Option<&'static str> {
        let deadline = Instant::now() + PATIENCE;
        loop {
            self.drain();
            if let Some(r) = self.seen[before..].iter().find_map(|e| match e {
                Event::Command {
                    command, refused, ..
                } if *command == cmd => Some(*refused),
                _ => None,
            }) {
                return r;
            }
            assert!(Instant::now() < deadline, "no answer to {cmd:?}");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Waits for a sample meeting `pred` and returns it.
    pub fn wait_for(&mut self, what: &str, pred: impl Fn(&Sample) -> bool) -> Sample {
        let deadline = Instant::now() + PATIENCE;
        loop {
            self.drain();
            if let Some(s) = self.last.filter(|s| pred(s)) {
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "timed out waiting for {what}: {:?}\nlast events: {:?}",
                self.last,
                &self.seen[self.seen.len().saturating_sub(8)..]
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Waits for an event meeting `pred` and returns it.
    pub fn wait_event(&mut self, what: &str, pred: impl Fn(&Event) -> bool) -> Event {
        let deadline = Instant::now() + PATIENCE;
        loop {
            self.drain();
            if let Some(e) = self.seen.iter().find(|e| pred(e)) {
                return *e;
            }
            assert!(
                Instant::now() < deadline,
                "timed out waiting for {what}; last events: {:?}",
                &self.seen[self.seen.len().saturating_sub(8)..]
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Shuts the loop down (ramp, quick stop, disable) and stops the simulator.
    pub fn finish(mut self) -> (Vec<Event>, SimSummary) {
        self.command(LoopCommand::Shutdown);
        self.control
            .take()
            .expect("once")
            .join()
            .expect("loop thread");
        self.drain();
        let summary = self
            .sim_thread
            .take()
            .expect("once")
            .stop()
            .expect("sim ran");
        (std::mem::take(&mut self.seen), summary)
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        // A failed test still stops both threads (the simulator as its handle drops).
        let _ = self.commands.push(LoopCommand::Shutdown);
    }
}
