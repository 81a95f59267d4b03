//! One service per socket path: an exclusive `flock` on `PATH.lock`, taken before the
//! socket is touched and before a frame is sent, held for the life of the service (the
//! kernel releases it when the process ends, however it ends). Under the lock, a file
//! at the socket's path is provably stale: any service serving it would hold the lock.

use std::collections::BTreeSet;
use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use nix::fcntl::{Flock, FlockArg};

/// Why the lock could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds it.
    #[error(
        "{socket} is in use: another sea-driver (or demo) holds {lock}; stop it, or pass another --socket",
        socket = socket.display(), lock = lock.display()
    )]
    Held {
        /// The socket path.
        socket: PathBuf,
        /// The lock file.
        lock: PathBuf,
    },
    /// The lock file cannot be opened or locked.
    #[error("cannot lock {}: {source}", lock.display())]
    Io {
        /// The lock file.
        lock: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// The held lock; released on drop.
#[derive(Debug)]
pub struct InstanceLock {
    _file: Flock<File>,
    /// The lock file.
    pub path: PathBuf,
    socket: PathBuf,
}

/// The sockets whose lock this process holds (for [`remove_if_stale_or_ours`], which a
/// signal's clean-up calls without the lock at hand).
fn held() -> &'static Mutex<BTreeSet<PathBuf>> {
    static HELD: OnceLock<Mutex<BTreeSet<PathBuf>>> = OnceLock::new();
    HELD.get_or_init(Mutex::default)
}

/// Removes the socket file at `socket` only when no other live service can be serving
/// it: this process holds its lock, or the lock is free and a connection is refused.
/// Returns whether it was removed. A leftover clean-up (a signal during start-up) must
/// never delete the socket of another service that runs.
pub fn remove_if_stale_or_ours(socket: &Path) -> bool {
    let ours = held().lock().map(|h| h.contains(socket)).unwrap_or(false);
    let stale = || {
        InstanceLock::take(socket).is_ok_and(|lock| {
            let refused = std::os::unix::net::UnixStream::connect(socket).is_err();
            drop(lock);
            refused
        })
    };
    (ours || stale()) && std::fs::remove_file(socket).is_ok()
}

impl Drop for InstanceLock {
    fn drop(&mut self) {
        if let Ok(mut h) = held().lock() {
            h.remove(&self.socket);
        }
    }
}

/// The lock file of a socket: `sea-driver.sock` -> `sea-driver.sock.lock`.
pub fn lock_path(socket: &Path) -> PathBuf {
    let mut name = socket.as_os_str().to_owned();
    name.push(".lock");
    PathBuf::from(name)
}

impl InstanceLock {
    /// Takes the lock of `socket` without waiting.
    pub fn take(socket: &Path) -> Result<Self, LockError> {
        let path = lock_path(socket);
        let io = |source| LockError::Io {
            lock: path.clone(),
            source,
        };
        if let Some(dir) = socket.parent()
            && Some(dir) == super::fallback_dir().as_deref()
        {
            super::private_dir(dir).map_err(io)?;
        }
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match Flock::lock(file, FlockArg::LockExclusiveNonblock) {
            Ok(f) => {
                if let Ok(mut h) = held().lock() {
                    h.insert(socket.to_path_buf());
                }
                Ok(Self {
                    _file: f,
                    path,
                    socket: socket.to_path_buf(),
                })
            }
            Err((_, nix::errno::Errno::EWOULDBLOCK)) => Err(LockError::Held {
                socket: socket.to_path_buf(),
                lock: path,
            }),
            Err((_, e)) => Err(io(e.into())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_service_on_the_path_is_refused_until_the_first_ends() {
        let socket = std::env::temp_dir().join(format!("sea-lock-{}.sock", std::process::id()));
        let first = InstanceLock::take(&socket).unwrap();
        let e = InstanceLock::take(&socket).unwrap_err();
        assert!(matches!(e, LockError::Held { .. }), "{e}");
        assert!(e.to_string().contains("another sea-driver"), "{e}");
        drop(first);
        let again = InstanceLock::take(&socket).unwrap();
        let _ = std::fs::remove_file(&again.path);
    }

    #[test]
    fn a_leftover_clean_up_removes_only_a_stale_socket_or_its_own() {
        let dir = std::env::temp_dir().join(format!("sea-stale-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let socket = dir.join("s.sock");
        // Another live service: it holds the lock (here a second open file's flock, as
        // another process's would be) and serves the path.
        let _listener = std::os::unix::net::UnixListener::bind(&socket).unwrap();
        let other = Flock::lock(
            OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(false)
                .open(lock_path(&socket))
                .unwrap(),
            FlockArg::LockExclusiveNonblock,
        )
        .unwrap();
        assert!(!remove_if_stale_or_ours(&socket), "a live service's socket");
        assert!(socket.exists());
        // Lock free but served (a service of an older version, without the lock).
        drop(other);
        assert!(
            !remove_if_stale_or_ours(&socket),
            "served: connect succeeds"
        );
        drop(_listener);
        // Lock free and refused: stale.
        assert!(remove_if_stale_or_ours(&socket));
        assert!(!socket.exists());
        // Our own, under our lock.
        let _l2 = std::os::unix::net::UnixListener::bind(&socket).unwrap();
        let lock = InstanceLock::take(&socket).unwrap();
        assert!(remove_if_stale_or_ours(&socket), "ours");
        drop(lock);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
