//! [`ShmOptions`]: the settings of one shm endpoint (frame size, limits, timing), with their
//! defaults and the ranges they are checked against.

use std::time::Duration;

use super::ShmError;

/// Settings of one endpoint. Use the same value in every process that uses the name;
/// `max_clients` must match, the rest only affects the local process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShmOptions {
    /// Client ports the endpoint admits (one per [`ShmClient`](super::ShmClient), across all
    /// processes). Default 32. The server's response pool holds `6 × max_clients` frames.
    pub max_clients: usize,
    /// Longest request or response, in bytes. Default 64 MiB.
    pub max_payload: usize,
    /// Largest number of payload bytes in one shared-memory sample; longer messages are split.
    /// Default 255 KiB, which with iceoryx2's headers fits a 256 KiB pool bucket.
    pub frame_size: usize,
    /// How often an idle server wakes (stop flag, cleanup) and how often a waiting client checks
    /// for a dead server. Default 100 ms.
    pub tick: Duration,
    /// How long the server keeps a half-transferred multi-frame call. Default 30 s.
    pub partial_ttl: Duration,
    /// How long to poll, yielding the CPU between polls, before blocking: a client after it
    /// sent a frame, a server after it answered one. On back-to-back traffic this saves waking
    /// a sleeping core (tens of µs in a VM); it costs at most this much CPU per call and nothing
    /// when idle. Zero blocks at once. Default 50 µs.
    pub spin: Duration,
}

impl Default for ShmOptions {
    fn default() -> Self {
        Self {
            max_clients: 32,
            max_payload: 64 << 20,
            frame_size: (255 << 10),
            tick: Duration::from_millis(100),
            partial_ttl: Duration::from_secs(30),
            spin: Duration::from_micros(50),
        }
    }
}

impl ShmOptions {
    pub(super) fn validate(&self) -> Result<(), ShmError> {
        let bad = |m: String| Err(ShmError::InvalidOptions(m));
        if self.max_clients == 0 || self.max_clients > 4096 {
            return bad(format!("max_clients {} not in 1..=4096", self.max_clients));
        }
        if self.frame_size < 1024 || self.frame_size > (64 << 20) {
            return bad(format!(
                "frame_size {} not in 1 KiB..=64 MiB",
                self.frame_size
            ));
        }
        if self.spin > Duration::from_millis(10) {
            return bad(format!("spin {:?} over 10 ms", self.spin));
        }
        if self.tick.is_zero() || self.tick > Duration::from_secs(10) {
            return bad(format!("tick {:?} not in (0, 10 s]", self.tick));
        }
        if self.partial_ttl.is_zero() {
            return bad("partial_ttl must be positive".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_are_validated() {
        assert!(ShmOptions::default().validate().is_ok());
        let opts = ShmOptions {
            frame_size: 10,
            ..ShmOptions::default()
        };
        assert!(matches!(opts.validate(), Err(ShmError::InvalidOptions(_))));
        let opts = ShmOptions {
            max_clients: 0,
            ..ShmOptions::default()
        };
        assert!(matches!(opts.validate(), Err(ShmError::InvalidOptions(_))));
    }
}
