//! The embedded demo: `vcan-sim` and `sea-driver` in this process on the in-memory bus,
//! the driver serving its socket as on the rig, so the dashboard connects through the
//! same code path. The driver runs paced at its rate in lockstep (waiting for each
//! cycle's TPDOs without a wall-clock deadline), so host stalls do not fault the demo.

use std::path::{Path, PathBuf};
use std::thread::JoinHandle;

use sea_canopen::bus::MemoryBus;
use sea_driver::control_loop::LoopOptions;
use sea_driver::controller_check::{self, CheckedController, ControllerRefused};
use sea_driver::service::{self, RunReport, ServiceConfig, ServiceError};
use sea_rig::Rig;
use tokio::sync::watch;
use vcan_sim::{Motion, SimConfig, SimError, SimThread, Simulator};

/// The shipped controllers the demo loads without `--controller`: the tuned order-3
/// controllers at the paper's four stiffnesses (the 0.6 Ks one first, in use at start),
/// the paper's PID, and with `--allow-nonrobust` the paper's printed 0.6 Ks
/// H-infinity controller ([`NONROBUST`]).
pub const SHIPPED: [(&str, &str); 6] = [
    (
        "tuned-order3-0.6.toml",
        include_str!("../../controllers/tuned-order3-0.6.toml"),
    ),
    (
        "tuned-order3-0.toml",
        include_str!("../../controllers/tuned-order3-0.toml"),
    ),
    (
        "tuned-order3-0.3.toml",
        include_str!("../../controllers/tuned-order3-0.3.toml"),
    ),
    (
        "tuned-order3-0.9.toml",
        include_str!("../../controllers/tuned-order3-0.9.toml"),
    ),
    (
        "paper-pid.toml",
        include_str!("../../controllers/paper-pid.toml"),
    ),
    (
        "paper-hinf-0.6.toml",
        include_str!("../../controllers/paper-hinf-0.6.toml"),
    ),
];

/// Shipped controllers that fail on plants of the rig profile's family (`sea-synth
/// analyze --rate 1000`: 58 of 98), loaded only with `--allow-nonrobust`.
pub const NONROBUST: [&str; 1] = ["paper-hinf-0.6.toml"];

/// The socket's default limits under this process's file limit (a warning on stderr
/// when they had to be lowered).
fn socket_limits() -> Result<service::SocketLimits, DemoError> {
    let (limits, warning) = service::SocketLimits::default()
        .fitted_to_process()
        .map_err(DemoError::Limits)?;
    if let Some(w) = warning {
        eprintln!("sea-tui: warning: {w}");
    }
    Ok(limits)
}

/// The demo's default motion: the paper's 0-6 Hz chirp of 1 rad over 10 s, repeated.
pub const DEFAULT_MOTION: &str = "chirp-repeat:0:6:1.0:10";

/// Why the demo could not start or ended badly.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// A controller was refused (unstable, or not passive enough at the rate).
    #[error(transparent)]
    Controller(#[from] ControllerRefused),
    /// The shipped controllers could not be written out.
    #[error("cannot write the shipped controllers to {path}")]
    Write {
        /// Where.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The simulator could not start or failed.
    #[error("the simulator failed")]
    Sim(#[from] SimError),
    /// The driver failed.
    #[error("the driver failed")]
    Driver(#[from] ServiceError),
    /// The process's file limit leaves no room for a client.
    #[error("{0}")]
    Limits(String),
    /// A thread could not be started or panicked.
    #[error("the demo's {0} thread failed")]
    Thread(&'static str),
}

/// How to run the demo.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Controller files; empty: the shipped ones ([`SHIPPED`]).
    pub controllers: Vec<PathBuf>,
    /// The hand's motion.
    pub motion: Motion,
    /// The socket the driver serves.
    pub socket: PathBuf,
    /// Where `r` records (default: the driver's `sea-recording-TIME.csv`).
    pub record: Option<PathBuf>,
    /// Run controllers whose passivity deficit exceeds the rig's margin.
    pub allow_nonpassive: bool,
    /// Run controllers that fail on a plant of the rig profile's family; without it
    /// the shipped list leaves out the paper's printed H-infinity controller.
    pub allow_nonrobust: bool,
}

impl DemoOptions {
    fn allow(&self) -> controller_check::Allow {
        controller_check::Allow {
            nonpassive: self.allow_nonpassive,
            nonrobust: self.allow_nonrobust,
        }
    }
}

/// A running demo; [`Demo::stop`] ends it (dropping it stops it without waiting).
#[derive(Debug)]
pub struct Demo {
    shutdown: watch::Sender<bool>,
    driver: Option<JoinHandle<Result<RunReport, ServiceError>>>,
    sim: Option<SimThread>,
    socket: PathBuf,
    scratch: Option<PathBuf>,
}

/// Where the demo writes the shipped controllers (removed when it stops).
pub fn scratch_dir() -> PathBuf {
    std::env::temp_dir().join(format!("sea-tui-demo-{}", std::process::id()))
}

/// Loads the controllers: the given files, or the shipped ones written to `scratch`.
fn load(
    opts: &DemoOptions,
    rig: &Rig,
    scratch: &Path,
) -> Result<Vec<CheckedController>, DemoError> {
    if !opts.controllers.is_empty() {
        return opts
            .controllers
            .iter()
            .map(|p| Ok(controller_check::load_checked(p, rig, opts.allow())?))
            .collect();
    }
    std::fs::create_dir_all(scratch).map_err(|source| DemoError::Write {
        path: scratch.to_path_buf(),
        source,
    })?;
    SHIPPED
        .iter()
        .filter(|(name, _)| opts.allow_nonrobust || !NONROBUST.contains(name))
        .map(|(name, text)| {
            let p = scratch.join(name);
            std::fs::write(&p, text).map_err(|source| DemoError::Write {
                path: p.clone(),
                source,
            })?;
            Ok(controller_check::load_checked(&p, rig, opts.allow())?)
        })
        .collect()
}

impl Demo {
    /// Starts the simulator and the driver (the drive stays disabled: the operator
    /// enables it).
    pub fn start(opts: DemoOptions) -> Result<Self, DemoError> {
        // A loaded host stalls threads for hundreds of ms: the simulated nodes'
        // heartbeats stay supervised, with 3 s of patience instead of 300 ms (as the
        // acceptance runner does).
        let rig = Rig {
            heartbeat_timeout_periods: 30,
            ..Rig::default()
        };
        let scratch = scratch_dir();
        let controllers = load(&opts, &rig, &scratch)?;
        let cfg = ServiceConfig {
            rig: rig.clone(),
            controllers,
            record: opts.record.clone(),
            socket: Some(opts.socket.clone()),
            socket_limits: socket_limits()?,
            systemd: Default::default(),
            rig_file: None,
            duration_s: None,
            enable_at_start: false,
            loop_opts: LoopOptions {
                lockstep: true,
                unpaced: false,
                ..LoopOptions::default()
            },
            realtime: Default::default(),
            bring_up: Default::default(),
            log: false,
        };
        let sim_cfg = SimConfig {
            rig,
            motion: opts.motion.clone(),
            ..SimConfig::default()
        };
        let (driver_bus, sim_bus) = MemoryBus::pair();
        let sim = Simulator::new(Box::new(sim_bus), sim_cfg)?;
        let sim =
            SimThread::spawn(sim, "demo-vcan-sim").map_err(|_| DemoError::Thread("simulator"))?;
        let (shutdown, rx) = watch::channel(false);
        let driver = std::thread::Builder::new()
            .name("demo-sea-driver".into())
            .spawn(move || {
                let rt = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .map_err(|source| ServiceError::Io {
                        what: "cannot start the demo driver's runtime",
                        path: PathBuf::new(),
                        source,
                    })?;
                rt.block_on(service::run(driver_bus, cfg, rx))
            })
            .map_err(|_| DemoError::Thread("driver"))?;
        Ok(Self {
            shutdown,
            driver: Some(driver),
            sim: Some(sim),
            socket: opts.socket,
            scratch: opts.controllers.is_empty().then_some(scratch),
        })
    }

    /// The socket the demo driver serves.
    pub fn socket(&self) -> &Path {
        &self.socket
    }

    /// The demo driver ended on its own (it failed to start, or faulted out).
    pub fn finished(&self) -> bool {
        self.driver.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Shuts the driver down (ramp, quick stop, disable, as at the end of any run),
    /// then the simulator; returns the driver's report.
    pub fn stop(mut self) -> Result<RunReport, DemoError> {
        let _ = self.shutdown.send(true);
        let report = self
            .driver
            .take()
            .map(|h| h.join().map_err(|_| DemoError::Thread("driver")))
            .transpose()?;
        if let Some(sim) = self.sim.take() {
            sim.stop()?;
        }
        match report {
            Some(r) => Ok(r?),
            None => Err(DemoError::Thread("driver")),
        }
    }
}

impl Drop for Demo {
    fn drop(&mut self) {
        // The simulator stops as its handle drops.
        let _ = self.shutdown.send(true);
        if let Some(d) = &self.scratch {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sea_driver::protocol::{ClientCommand, Hello, PROTOCOL_VERSION, ServerMessage};
    use sea_driver::telemetry::LoopState;
    use std::io::{BufRead, BufReader, Write};
    use std::os::unix::net::UnixStream;
    use std::time::{Duration, Instant};

    /// The demo serves the shipped controllers on its socket, enables on command and
    /// streams samples; stopping it ends the run cleanly.
    #[test]
    fn the_demo_serves_the_dashboard_protocol() {
        let socket =
            std::env::temp_dir().join(format!("sea-tui-demo-test-{}.sock", std::process::id()));
        let demo = Demo::start(DemoOptions {
            controllers: Vec::new(),
            motion: DEFAULT_MOTION.parse().unwrap(),
            socket: socket.clone(),
            record: None,
            allow_nonpassive: false,
            allow_nonrobust: false,
        })
        .unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        let stream = loop {
            match UnixStream::connect(demo.socket()) {
                Ok(s) => break s,
                Err(e) if Instant::now() < deadline => {
                    let _ = e;
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(e) => panic!("the demo socket never came up: {e}"),
            }
        };
        stream
            .set_read_timeout(Some(Duration::from_secs(10)))
            .unwrap();
        let mut w = stream.try_clone().unwrap();
        let mut r = BufReader::new(stream);
        let mut line = String::new();
        r.read_line(&mut line).unwrap();
        let Ok(ServerMessage::Hello(Hello {
            version,
            controllers,
            lockstep,
            ..
        })) = serde_json::from_str(&line)
        else {
            panic!("no hello: {line}")
        };
        assert_eq!(
            version, PROTOCOL_VERSION,
            "the driver speaks the dashboard's protocol"
        );
        assert_eq!(controllers.len(), SHIPPED.len() - NONROBUST.len());
        assert!(lockstep);
        assert!(controllers.iter().all(|c| c.design_bounds.is_some()));
        let enable = ClientCommand::Enable { id: Some(1) };
        writeln!(w, "{}", serde_json::to_string(&enable).unwrap()).unwrap();
        let (mut ok, mut running) = (false, false);
        while !(ok && running) {
            line.clear();
            r.read_line(&mut line).unwrap();
            // Every line the driver sends decodes as the protocol's types.
            match serde_json::from_str(&line).unwrap_or_else(|e| panic!("{line}: {e}")) {
                ServerMessage::Reply {
                    id: Some(1),
                    ok: accepted,
                    error,
                    ..
                } => {
                    assert!(accepted, "{error:?}");
                    ok = true;
                }
                ServerMessage::Samples { samples } => {
                    running |= samples.iter().any(|s| s.state == LoopState::Running);
                }
                _ => {}
            }
            assert!(Instant::now() < deadline, "never ran");
        }
        let report = demo.stop().unwrap();
        assert!(report.faults.is_empty(), "{:?}", report.faults);
        assert!(report.table2.samples > 0);
    }
}
