//! What the control thread asks of the OS: an absolute-deadline clock
//! (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`), SCHED_FIFO priority, locked
//! memory and CPU pinning. The few `unsafe` calls of the crate live here, each a plain
//! libc call on a local value.
#![allow(unsafe_code)]

use std::io;

/// Nanoseconds on `CLOCK_MONOTONIC`.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until `CLOCK_MONOTONIC` reads `deadline_ns` (absolute: no drift).
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with
        // TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// A periodic schedule of absolute deadlines.
#[derive(Debug, Clone, Copy)]
pub struct Schedule {
    /// Period, ns.
    pub period_ns: u64,
    next_ns: u64,
}

impl Schedule {
    /// A schedule whose first deadline is one period from now.
    pub fn start(period_ns: u64) -> Self {
        Self {
            period_ns,
            next_ns: monotonic_ns() + period_ns,
        }
    }

    /// Sleeps until the next deadline and returns how late the thread woke, ns. When
    /// more than a whole period late, the schedule restarts from now instead of
    /// bursting cycles to catch up; `missed` then counts the deadlines skipped.
    pub fn wait(&mut self) -> Wake {
        sleep_until_ns(self.next_ns);
        let now = monotonic_ns();
        let late_ns = now.saturating_sub(self.next_ns);
        let missed = late_ns / self.period_ns;
        if missed > 0 {
            self.next_ns = now + self.period_ns;
        } else {
            self.next_ns += self.period_ns;
        }
        Wake {
            now_ns: now,
            late_ns,
            missed,
        }
    }

    /// The next deadline, ns.
    pub fn next_ns(&self) -> u64 {
        self.next_ns
    }
}

/// The result of one [`Schedule::wait`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    /// When the thread woke, ns.
    pub now_ns: u64,
    /// How late after its deadline, ns.
    pub late_ns: u64,
    /// Whole periods skipped.
    pub missed: u64,
}

/// Gives the calling thread SCHED_FIFO at `priority` (1..=99). Needs CAP_SYS_NICE or
/// an rtprio limit (`LimitRTPRIO=` in systemd, `ulimit -r`).
pub fn set_fifo_priority(priority: i32) -> io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Locks all current and future pages in RAM (no page faults in the loop). Needs
/// CAP_IPC_LOCK or a memlock limit (`LimitMEMLOCK=infinity`).
pub fn lock_memory() -> io::Result<()> {
    // SAFETY: no pointers involved.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Pins the calling thread to CPU `cpu`.
pub fn pin_to_cpu(cpu: usize) -> io::Result<()> {
    // SAFETY: cpu_set_t is plain data; CPU_ZERO/CPU_SET write within it; pid 0 is the
    // calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_ZERO(&mut set);
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set) == 0 {
            Ok(())
        } else {
            Err(io::Error::last_os_error())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The clock is monotonic and an absolute sleep never returns early.
    #[test]
    fn absolute_sleep_is_never_early() {
        let t0 = monotonic_ns();
        sleep_until_ns(t0 + 2_000_000);
        assert!(monotonic_ns() >= t0 + 2_000_000);
        let mut s = Schedule::start(1_000_000);
        let first = s.next_ns();
        let w = s.wait();
        assert!(w.now_ns >= first);
        assert!(s.next_ns() > first);
    }
}
