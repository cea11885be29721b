//! Batches sampled from the replay service on a background thread, a fixed number ahead of the
//! update, so sampling (and the rate limiter's waits) overlap the SAC update. The same thread
//! sends prioritized replay's priority updates ([`Prefetch::update_priorities`]) before its
//! next sample, so they cost the update loop nothing but a channel send.

use maxent_proto::client::{ReplayClient, SampledBatch};
use maxent_proto::stop::Stop;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Batches kept ready ahead of the update.
pub const PREFETCH_DEPTH: usize = 2;

/// Why no batch came.
#[derive(Debug, thiserror::Error)]
pub enum PrefetchError {
    #[error("replay client: {0}")]
    Gone(String),
    #[error("no batch from replay for {secs} s (last error: {last})")]
    Timeout { secs: u64, last: String },
    #[error("stopped while waiting for replay")]
    Stopped,
    #[error("starting the prefetch thread: {0}")]
    Spawn(#[from] std::io::Error),
}

/// Keys, their new priorities, and the table's new β (if it changes).
type Priorities = (Vec<u64>, Vec<f64>, Option<f64>);

/// The prefetching thread's output.
pub struct Prefetch {
    rx: mpsc::Receiver<SampledBatch>,
    priorities: mpsc::Sender<Priorities>,
    last_error: Arc<Mutex<Option<String>>>,
}

impl Prefetch {
    /// Starts sampling `batch` transitions at a time from `table` of the replay at `url`.
    pub fn start(url: &str, table: &str, batch: usize) -> Result<Self, PrefetchError> {
        let (tx, rx) = mpsc::sync_channel(PREFETCH_DEPTH);
        let (prio_tx, prio_rx) = mpsc::channel::<Priorities>();
        let last_error = Arc::new(Mutex::new(None));
        let (url, table, err) = (url.to_string(), table.to_string(), last_error.clone());
        // The client lives on its thread (an shm client is not Send); a connect error shows
        // up through `last_error` like any other.
        std::thread::Builder::new()
            .name("prefetch".into())
            .spawn(move || {
                let mut client = match ReplayClient::connect(&url) {
                    Ok(c) => c,
                    Err(e) => {
                        *err.lock().unwrap() = Some(e.to_string());
                        return;
                    }
                };
                loop {
                    // Priorities of earlier batches first, so the next draw sees them. Keys
                    // evicted meanwhile are skipped by replay; a failed call loses only a
                    // priority refresh, and is logged.
                    while let Ok((keys, prios, beta)) = prio_rx.try_recv() {
                        let t = Duration::from_secs(1);
                        if let Err(e) = client.update_priorities(&table, &keys, &prios, beta, t) {
                            tracing::debug!("update priorities: {e}");
                        }
                    }
                    match client.sample(&table, batch, Duration::from_secs(1)) {
                        Ok(s) => {
                            if tx.send(s).is_err() {
                                return; // the learner is done
                            }
                        }
                        Err(e) => {
                            // Waiting for data (rate limiter) or for a restarting service.
                            tracing::debug!("sample: {e}");
                            *err.lock().unwrap() = Some(e.to_string());
                            std::thread::sleep(Duration::from_millis(10));
                        }
                    }
                }
            })?;
        Ok(Self {
            rx,
            priorities: prio_tx,
            last_error,
        })
    }

    /// Queues new priorities for sampled `keys` (prioritized tables), with the table's new β
    /// if it changes; the prefetch thread sends them before its next sample.
    pub fn update_priorities(&self, keys: Vec<u64>, priorities: Vec<f64>, beta: Option<f64>) {
        // Only fails when the thread has ended, which `next` reports.
        let _ = self.priorities.send((keys, priorities, beta));
    }

    /// The next batch; an error once nothing came for `timeout`, or when `stop` is requested.
    pub fn next(&self, timeout: Duration, stop: &Stop) -> Result<SampledBatch, PrefetchError> {
        let t0 = Instant::now();
        loop {
            match self.rx.recv_timeout(Duration::from_millis(500)) {
                Ok(s) => return Ok(s),
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    return Err(PrefetchError::Gone(self.error()))
                }
                Err(mpsc::RecvTimeoutError::Timeout) if t0.elapsed() >= timeout => {
                    return Err(PrefetchError::Timeout {
                        secs: timeout.as_secs(),
                        last: self.error(),
                    })
                }
                Err(mpsc::RecvTimeoutError::Timeout) if stop.requested() => {
                    return Err(PrefetchError::Stopped)
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
            }
        }
    }

    fn error(&self) -> String {
        self.last_error
            .lock()
            .unwrap()
            .clone()
            .unwrap_or_else(|| "none".into())
    }
}
