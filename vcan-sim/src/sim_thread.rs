//! A simulator running on a thread of its own, beside the driver in the same process
//! (the acceptance runner, the tests, the dashboard's demo).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use crate::simulator::{SimError, SimSummary, Simulator};

/// A running simulator; dropping it stops the simulator without waiting.
#[derive(Debug)]
pub struct SimThread {
    stop: StopOnDrop,
    thread: JoinHandle<Result<SimSummary, SimError>>,
}

/// Raises the simulator's stop flag when dropped.
#[derive(Debug)]
struct StopOnDrop(Arc<AtomicBool>);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

impl SimThread {
    /// Runs `sim` on a new thread called `name`.
    pub fn spawn(sim: Simulator, name: &str) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || sim.run(flag))?;
        Ok(Self {
            stop: StopOnDrop(stop),
            thread,
        })
    }

    /// Stops the simulator and waits for its summary.
    pub fn stop(self) -> Result<SimSummary, SimError> {
        let Self { stop, thread } = self;
        drop(stop);
        thread.join().map_err(|_| SimError::Panicked)?
    }
}
