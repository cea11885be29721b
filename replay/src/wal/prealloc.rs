//! Segment files filled with zeros ahead of use, so that a group commit's `fdatasync` writes
//! only data.
//!
//! An append that grows a file makes `fdatasync` write the file's new size too: on ext4 that is
//! a journal commit on every sync. Writing into space the file already has (allocated and
//! written, not just reserved with `fallocate`, whose unwritten extents need the same journal
//! commit when first written) leaves only the data to flush. Measured on the 2-vCPU AMD EPYC
//! dev machine (ext4 on a virtual disk) in a test loop of 60 kB records, each followed by
//! `fdatasync`, three interleaved rounds: appending gave 104 / 78 / 88 MB/s (median sync
//! 349 / 485 / 425 µs); writing into a zero-filled 64 MiB file gave 143 / 109 / 119 MB/s
//! (175 / 247 / 217 µs). `fallocate` alone gave no gain.
//!
//! End to end (`maxent bench replay`, 1024-transition inserts, fsync per ack, same machine,
//! five rounds interleaved with the binary before this): one shm writer 1.65–2.03 → 1.99–2.76 M
//! transitions/s (medians 1.89 → 2.27), one gRPC writer 1.34–1.70 → 1.54–2.10 (1.38 → 1.89);
//! 16 writers, whose group commits already share each sync, within noise in that hour but
//! 6% (shm) and 12% (gRPC) slower at the median of six runs in hours when the disk was slow:
//! there the zeros cost more disk time than they save (bench/README.md). The median latency
//! of one writer's insert fell from about 450 to 290 µs; its p99 rose from about 0.8 to
//! 1.7 ms, the syncs that queue behind a chunk of zeros. So the log asks for a zero-filled
//! segment only while its recent group commits are small (`PREALLOC_MAX_GROUP_BYTES` in
//! `writer.rs`): 16 shm writers, whose groups run to ~890 kB, then got 5.68 M transitions/s
//! against 4.89 (medians of five interleaved runs).
//!
//! [`Preallocator`] runs one background thread that, on request, writes a temporary file
//! `wal-prealloc-<n>.tmp` of `segment_bytes` zeros, 256 KiB at a time (see `write_out`), and
//! syncs it. The log's writer takes it when
//! a segment rolls (see `Active::from_prepared`): it writes the segment header at the start,
//! syncs it, and only then renames the file to its segment name, so a file under a segment name
//! always has a valid header. A prepared segment's unused end is zeros, which recovery reads as
//! the clean end of that segment. When no prepared file is ready the writer creates a plain
//! segment as before, so a slow disk only loses the gain. Temporary files left by a crash are
//! removed when the log is opened.
//!
//! The price: one extra segment of disk space (64 MiB by default), and the zeros written once.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;

const PREFIX: &str = "wal-prealloc-";
const SUFFIX: &str = ".tmp";

/// A zero-filled file ready to become a segment.
#[derive(Debug)]
pub(super) struct Prepared {
    pub file: File,
    pub path: PathBuf,
}

#[derive(Default)]
struct State {
    /// A request not yet picked up by the thread.
    wanted: bool,
    /// The thread is filling a file.
    busy: bool,
    ready: Option<Prepared>,
    stop: bool,
    /// Set after a failure: no more attempts (the writer falls back to plain segments).
    broken: bool,
}

struct Inner {
    state: Mutex<State>,
    cv: Condvar,
}

fn lock(m: &Mutex<State>) -> MutexGuard<'_, State> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The background thread preparing the next segment, one file at a time.
pub(super) struct Preallocator {
    inner: Arc<Inner>,
    thread: Option<JoinHandle<()>>,
}

impl Preallocator {
    /// Starts the thread, which fills files of `bytes` zeros in `dir` on request.
    pub fn start(dir: &Path, bytes: u64) -> io::Result<Self> {
        let inner = Arc::new(Inner {
            state: Mutex::new(State::default()),
            cv: Condvar::new(),
        });
        let (i2, dir) = (Arc::clone(&inner), dir.to_path_buf());
        let thread = std::thread::Builder::new()
            .name("wal-prealloc".into())
            .spawn(move || run(&i2, &dir, bytes))?;
        Ok(Self {
            inner,
            thread: Some(thread),
        })
    }

    /// Asks for a file to be prepared unless one is ready or on its way; cheap.
    pub fn request(&self) {
        let mut s = lock(&self.inner.state);
        if s.ready.is_none() && !s.busy && !s.wanted && !s.broken && !s.stop {
            s.wanted = true;
            self.inner.cv.notify_all();
        }
    }

    /// The prepared file, if one is ready; never waits.
    pub fn take(&self) -> Option<Prepared> {
        lock(&self.inner.state).ready.take()
    }

    /// Whether a prepared file is ready to take.
    pub fn is_ready(&self) -> bool {
        lock(&self.inner.state).ready.is_some()
    }
}

impl Drop for Preallocator {
    /// Stops the thread (a fill in progress stops at its next chunk) and removes an unused file.
    fn drop(&mut self) {
        lock(&self.inner.state).stop = true;
        self.inner.cv.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if let Some(p) = lock(&self.inner.state).ready.take() {
            drop(p.file);
            let _ = fs::remove_file(&p.path);
        }
    }
}

fn run(inner: &Inner, dir: &Path, bytes: u64) {
    let mut n = 0u64;
    loop {
        {
            let mut s = lock(&inner.state);
            while !s.wanted && !s.stop {
                s = inner.cv.wait(s).unwrap_or_else(|e| e.into_inner());
            }
            if s.stop {
                return;
            }
            s.wanted = false;
            s.busy = true;
        }
        n += 1;
        let path = dir.join(format!("{PREFIX}{n}{SUFFIX}"));
        let result = fill(&path, bytes, || lock(&inner.state).stop);
        let mut s = lock(&inner.state);
        s.busy = false;
        match result {
            Ok(Some(file)) => s.ready = Some(Prepared { file, path }),
            Ok(None) => {
                let _ = fs::remove_file(&path);
                return;
            }
            Err(e) => {
                let _ = fs::remove_file(&path);
                tracing::warn!(
                    wal = %dir.display(),
                    "cannot prepare the next WAL segment ({e}); segments will grow as they are written"
                );
                s.broken = true;
            }
        }
    }
}

/// Writes `bytes` zeros to a new file at `path` and syncs it; `None` when `stopped` turned true.
fn fill(path: &Path, bytes: u64, stopped: impl Fn() -> bool) -> io::Result<Option<File>> {
    const CHUNK: usize = 256 << 10;
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)?;
    let zeros = vec![0u8; CHUNK];
    let mut done = 0u64;
    while done < bytes {
        if stopped() {
            return Ok(None);
        }
        let n = (bytes - done).min(CHUNK as u64) as usize;
        file.write_all(&zeros[..n])?;
        write_out(&file, done, n as u64)?;
        done += n as u64;
    }
    file.sync_all()?;
    Ok(Some(file))
}

/// Writes the range out to the disk and waits for it, without the cache flush and journal
/// commit of an `fdatasync`: the zeros reach the disk a chunk at a time, so the log's own
/// syncs never wait behind a whole segment of them (one `sync_all` of 64 MiB at the end
/// raised the p99 of 16 writers' inserts from about 8 to 80 ms in `bench replay`), and they
/// do not pay for a flush per chunk either (which doubled the one-writer p50 in a test loop).
#[cfg(target_os = "linux")]
fn write_out(file: &File, offset: u64, len: u64) -> io::Result<()> {
    use std::os::fd::AsRawFd;
    let flags = libc::SYNC_FILE_RANGE_WAIT_BEFORE
        | libc::SYNC_FILE_RANGE_WRITE
        | libc::SYNC_FILE_RANGE_WAIT_AFTER;
    // SAFETY: the descriptor is open for the life of `file`; the call reads no memory of ours.
    let r = unsafe { libc::sync_file_range(file.as_raw_fd(), offset as i64, len as i64, flags) };
    if r == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Elsewhere, a data sync per chunk.
#[cfg(not(target_os = "linux"))]
fn write_out(file: &File, _offset: u64, _len: u64) -> io::Result<()> {
    file.sync_data()
}

/// Removes the `wal-prealloc-*.tmp` files in `dir` (left by a process that died).
pub(super) fn remove_leftovers(dir: &Path) -> io::Result<()> {
    for entry in fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        if name.starts_with(PREFIX) && name.ends_with(SUFFIX) {
            fs::remove_file(entry.path())?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::tmpdir;
    use std::time::{Duration, Instant};

    fn wait_ready(p: &Preallocator) {
        let t0 = Instant::now();
        while !p.is_ready() {
            assert!(t0.elapsed() < Duration::from_secs(20), "no file prepared");
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    #[test]
    fn prepares_zero_files_on_request_and_cleans_up() {
        let dir = tmpdir("wal", "prealloc");
        fs::create_dir_all(&dir).unwrap();
        fs::write(dir.join("wal-prealloc-7.tmp"), b"left by a crash").unwrap();
        fs::write(dir.join("other.tmp"), b"not ours").unwrap();
        remove_leftovers(&dir).unwrap();
        let p = Preallocator::start(&dir, 3 << 20 | 5).unwrap();
        assert!(!dir.join("wal-prealloc-7.tmp").exists(), "leftover kept");
        assert!(dir.join("other.tmp").exists(), "a file not ours went");
        assert!(p.take().is_none(), "ready before any request");
        p.request();
        wait_ready(&p);
        let got = p.take().unwrap();
        let bytes = fs::read(&got.path).unwrap();
        assert_eq!(bytes.len(), 3 << 20 | 5);
        assert!(bytes.iter().all(|&b| b == 0));
        assert!(p.take().is_none(), "taken twice");
        // A second request gives a different file; dropping removes it unused.
        p.request();
        wait_ready(&p);
        drop(p);
        let mut names: Vec<String> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        let taken = got.path.file_name().unwrap().to_str().unwrap().to_owned();
        assert_eq!(names, vec!["other.tmp".to_owned(), taken]);
        let _ = fs::remove_dir_all(&dir);
    }
}
