//! Asking a process to stop: a [`Stop`] that every long loop polls, so a process stops at a
//! point of its choosing (a learner checkpoints, an actor ships what it holds, `maxent up` stops
//! its children in order) instead of dying mid-write.
//!
//! A process run by the binary uses [`Stop::on_signals`] (SIGINT and SIGTERM set it); a test that
//! runs a process in-process makes a [`Stop::new`] and calls [`Stop::request`] itself.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Set by SIGINT or SIGTERM once [`Stop::on_signals`] installed the handlers.
static SIGNALLED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    SIGNALLED.store(true, Ordering::SeqCst);
}

/// A request to stop, shared by clones.
#[derive(Clone, Debug, Default)]
pub struct Stop {
    flag: Arc<AtomicBool>,
    signals: bool,
}

impl Stop {
    /// A stop that only [`Stop::request`] sets.
    pub fn new() -> Self {
        Self::default()
    }

    /// A stop that SIGINT and SIGTERM set (installs the handlers; idempotent). After this the
    /// signals no longer kill the process: its loops must poll [`Stop::requested`].
    pub fn on_signals() -> Self {
        let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe {
            libc::signal(libc::SIGINT, handler);
            libc::signal(libc::SIGTERM, handler);
        }
        Self {
            flag: Arc::default(),
            signals: true,
        }
    }

    /// Asks every holder of this stop (and its clones) to stop.
    pub fn request(&self) {
        self.flag.store(true, Ordering::SeqCst);
    }

    /// Whether a stop was requested (or, for [`Stop::on_signals`], a signal arrived).
    pub fn requested(&self) -> bool {
        self.flag.load(Ordering::SeqCst) || (self.signals && SIGNALLED.load(Ordering::SeqCst))
    }

    /// Sleeps up to `d`, waking early (in steps of at most 20 ms) when a stop is requested.
    /// Returns whether one was.
    pub fn sleep(&self, d: std::time::Duration) -> bool {
        let until = std::time::Instant::now() + d;
        loop {
            if self.requested() {
                return true;
            }
            let now = std::time::Instant::now();
            if now >= until {
                return false;
            }
            std::thread::sleep((until - now).min(std::time::Duration::from_millis(20)));
        }
    }
}

/// Sends SIGTERM to process `pid`.
pub fn terminate(pid: u32) {
    // SAFETY: kill(2) has no memory-safety preconditions.
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGTERM);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clones_share_the_request() {
        let s = Stop::new();
        let c = s.clone();
        assert!(!c.requested());
        s.request();
        assert!(c.requested());
        assert!(c.sleep(std::time::Duration::from_secs(10)));
        assert!(!Stop::new().sleep(std::time::Duration::from_millis(1)));
    }
}
