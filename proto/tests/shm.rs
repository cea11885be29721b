//! Tests of the shared-memory transport (`maxent_proto::shm`): round trips small and large,
//! limits, many concurrent clients, no server, a SIGKILLed server and its restart, idle CPU,
//! and printed latency/throughput figures. The server runs in a thread or, where process
//! boundaries matter, in a child process (this test binary re-run as `child_server_process`).
//!
//! The tests take turns (one global lock) so the timings are not disturbed by each other.

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use maxent_proto::shm::{RoundHandler, ShmClient, ShmError, ShmOptions, ShmServer};

const TIMEOUT: Duration = Duration::from_secs(5);

fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// An endpoint name no other test (or earlier run) uses.
fn unique_name(tag: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("test/{tag}-{}-{nanos}", std::process::id())
}

/// Deterministic bytes that differ per `seed` and position.
fn pattern(len: usize, seed: u64) -> Vec<u8> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect()
}

/// A server in a thread of this process; stops and joins on drop.
struct ThreadServer {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl ThreadServer {
    fn start(
        name: &str,
        opts: ShmOptions,
        handler: impl FnMut(&[u8]) -> Vec<u8> + Send + 'static,
    ) -> Self {
        let server = ShmServer::bind(name, opts).expect("bind");
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let handle = std::thread::spawn(move || {
            server.serve(handler, &flag).expect("serve");
        });
        Self {
            stop,
            handle: Some(handle),
        }
    }
}

impl Drop for ThreadServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Set in the environment of a child server process: `NAME MODE SPIN_MICROS`.
const CHILD_ENV: &str = "MAXENT_SHM_TEST_CHILD";

/// The body of a child server process: this test binary, started by [`ChildServer`] with
/// `CHILD_ENV` set, runs only this test. Like the `shm_echo` example, it binds the name, prints
/// `ready` and answers until stdin closes: `echo` returns the request, `ack` its length as 8
/// little-endian bytes. (Re-running this binary, rather than the example, keeps the child in
/// step with the library under test without a nested `cargo build`, which would wait for the
/// target directory's lock while other builds run.)
#[test]
#[ignore = "runs only as the child process of other tests"]
fn child_server_process() {
    let Ok(spec) = std::env::var(CHILD_ENV) else {
        return;
    };
    let mut parts = spec.split_whitespace();
    let (Some(name), Some(mode), Some(spin)) = (parts.next(), parts.next(), parts.next()) else {
        panic!("{CHILD_ENV}={spec:?} is not NAME MODE SPIN_MICROS");
    };
    let ack = mode == "ack";
    let opts = ShmOptions {
        spin: Duration::from_micros(spin.parse().expect("SPIN_MICROS")),
        ..ShmOptions::default()
    };
    let server = ShmServer::bind(name, opts).expect("bind");
    let stop = Arc::new(AtomicBool::new(false));
    let on_eof = Arc::clone(&stop);
    std::thread::spawn(move || {
        let mut sink = String::new();
        while std::io::stdin()
            .read_line(&mut sink)
            .map(|n| n > 0)
            .unwrap_or(false)
        {}
        on_eof.store(true, Ordering::Relaxed);
    });
    println!("ready");
    server
        .serve(
            |req| {
                if ack {
                    (req.len() as u64).to_le_bytes().to_vec()
                } else {
                    req.to_vec()
                }
            },
            &stop,
        )
        .expect("serve");
}

/// A server in a child process (this test binary running [`child_server_process`]); killed on
/// drop.
struct ChildServer {
    child: Child,
    _stdin: ChildStdin,
}

impl ChildServer {
    /// `mode` is `echo` or `ack`; the server uses the default spin.
    fn start(name: &str, mode: &str) -> Self {
        let spin = ShmOptions::default().spin.as_micros().to_string();
        Self::start_with(name, &[mode, &spin])
    }

    /// `args` is `[mode, spin_micros]`.
    fn start_with(name: &str, args: &[&str]) -> Self {
        let exe = std::env::current_exe().expect("current_exe");
        let mut child = Command::new(exe)
            .args([
                "--exact",
                "child_server_process",
                "--ignored",
                "--nocapture",
            ])
            .args(["--test-threads", "1", "--quiet"])
            .env(CHILD_ENV, format!("{name} {}", args.join(" ")))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn the child server");
        let stdin = child.stdin.take().expect("stdin");
        let mut stdout = BufReader::new(child.stdout.take().expect("stdout"));
        // The test harness prints a line or two of its own first.
        let mut line = String::new();
        loop {
            line.clear();
            let n = stdout.read_line(&mut line).expect("read from the child");
            assert!(n > 0, "the child server exited before it was ready");
            if line.trim() == "ready" {
                break;
            }
        }
        Self {
            child,
            _stdin: stdin,
        }
    }
    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// SIGKILL, then reap.
    fn kill(mut self) {
        self.child.kill().expect("kill");
        self.child.wait().expect("wait");
    }
}

impl Drop for ChildServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// CPU time of all threads of a process, in nanoseconds (Linux schedstat).
fn cpu_ns(pid: u32) -> u64 {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).expect("read /proc task dir");
    tasks
        .map(|task| {
            let path = task.expect("task entry").path().join("schedstat");
            let stat = std::fs::read_to_string(path).expect("read schedstat");
            stat.split_whitespace()
                .next()
                .and_then(|ns| ns.parse::<u64>().ok())
                .expect("schedstat format")
        })
        .sum()
}

#[test]
fn round_trip_small_and_8_mib() {
    let _turn = serial();
    let name = unique_name("roundtrip");
    let _server = ThreadServer::start(&name, ShmOptions::default(), |req| req.to_vec());
    let client = ShmClient::connect(&name, ShmOptions::default()).expect("connect");

    for (len, seed) in [
        (0, 1),
        (1, 2),
        (100, 3),
        (64 << 10, 4),
        (8 << 20, 5),
        (100, 6),
    ] {
        let request = pattern(len, seed);
        let response = client.call(&request, TIMEOUT).expect("call");
        assert_eq!(response.len(), len);
        assert!(response == request, "echo of {len} bytes differs");
    }
}

#[test]
fn frame_boundaries_and_mixed_sizes() {
    let _turn = serial();
    let name = unique_name("frames");
    let opts = ShmOptions {
        frame_size: 4096,
        ..ShmOptions::default()
    };
    // The response differs from the request, so a mix-up between calls would show.
    let _server = ThreadServer::start(&name, opts.clone(), |req| {
        let mut r = req.to_vec();
        r.reverse();
        r.push(0xAB);
        r
    });
    let client = ShmClient::connect(&name, opts).expect("connect");
    for (i, len) in [4095, 4096, 4097, 8191, 8192, 8193, 3 * 4096 + 7, 0, 50_000]
        .into_iter()
        .enumerate()
    {
        let request = pattern(len, i as u64 + 10);
        let mut expected = request.clone();
        expected.reverse();
        expected.push(0xAB);
        assert_eq!(client.call(&request, TIMEOUT).expect("call"), expected);
    }
}

#[test]
fn limits_give_clear_errors() {
    let _turn = serial();
    let name = unique_name("limits");
    let server_opts = ShmOptions {
        max_payload: 1 << 20,
        ..ShmOptions::default()
    };
    let _server = ThreadServer::start(&name, server_opts, |req| {
        if req.first() == Some(&1) {
            vec![0; 2 << 20] // over the server's limit
        } else {
            req.to_vec()
        }
    });

    // The client's own limit is checked before anything is sent.
    let small = ShmOptions {
        max_payload: 1000,
        ..ShmOptions::default()
    };
    let client = ShmClient::connect(&name, small).expect("connect");
    let err = client.call(&[0; 1001], TIMEOUT).unwrap_err();
    assert!(
        matches!(
            err,
            ShmError::RequestTooLarge {
                len: 1001,
                max: 1000
            }
        ),
        "{err}"
    );
    assert_eq!(client.call(&[0; 1000], TIMEOUT).unwrap().len(), 1000);

    // The server's limits come back as errors too, and the server keeps serving.
    let client = ShmClient::connect(&name, ShmOptions::default()).expect("connect");
    let err = client.call(&vec![0; 3 << 20], TIMEOUT).unwrap_err();
    assert!(
        matches!(err, ShmError::RequestTooLarge { len, max } if len == 3 << 20 && max == 1 << 20),
        "{err}"
    );
    let err = client.call(&[1, 2, 3], TIMEOUT).unwrap_err();
    assert!(
        matches!(err, ShmError::ResponseTooLarge { len, max } if len == 2 << 20 && max == 1 << 20),
        "{err}"
    );
    assert_eq!(client.call(&[2, 3], TIMEOUT).unwrap(), vec![2, 3]);

    // A second live server under the same name is refused.
    let err = ShmServer::bind(&name, ShmOptions::default()).unwrap_err();
    assert!(matches!(err, ShmError::AddressInUse { .. }), "{err}");
}

#[test]
fn shared_client_and_server_respect_their_limits() {
    let _turn = serial();
    let name = unique_name("shared");
    let server = Arc::new(ShmServer::bind(&name, ShmOptions::default()).expect("bind"));
    let stop = Arc::new(AtomicBool::new(false));
    let serving = {
        let (server, stop) = (Arc::clone(&server), Arc::clone(&stop));
        std::thread::spawn(move || {
            server.serve(
                |req| {
                    std::thread::sleep(Duration::from_millis(400));
                    req.to_vec()
                },
                &stop,
            )
        })
    };
    std::thread::sleep(Duration::from_millis(50));
    // One thread serving is enough: a second one is refused rather than left waiting.
    let err = server
        .serve_once(|r| r.to_vec(), Duration::ZERO)
        .unwrap_err();
    assert!(matches!(err, ShmError::Busy { .. }), "{err}");

    // A call stuck behind another thread's call on the same client still keeps its timeout.
    let client = Arc::new(ShmClient::connect(&name, ShmOptions::default()).expect("connect"));
    let slow = {
        let client = Arc::clone(&client);
        std::thread::spawn(move || client.call(b"slow", TIMEOUT))
    };
    std::thread::sleep(Duration::from_millis(50));
    let started = Instant::now();
    let err = client
        .call(b"quick", Duration::from_millis(100))
        .unwrap_err();
    let took = started.elapsed();
    assert!(matches!(err, ShmError::Timeout { .. }), "{err}");
    assert!(took < Duration::from_millis(300), "took {took:?}");
    assert_eq!(slow.join().unwrap().expect("slow call"), b"slow");

    // A server slower than the timeout: Timeout, and the client stays usable.
    let err = client
        .call(b"late", Duration::from_millis(100))
        .unwrap_err();
    assert!(matches!(err, ShmError::Timeout { .. }), "{err}");
    assert_eq!(client.call(b"again", TIMEOUT).unwrap(), b"again");

    stop.store(true, Ordering::Relaxed);
    serving.join().unwrap().expect("serve");
}

#[test]
fn sixteen_clients_two_hundred_calls_each() {
    let _turn = serial();
    let name = unique_name("many");
    let handled = Arc::new(AtomicUsize::new(0));
    let count = Arc::clone(&handled);
    let _server = ThreadServer::start(&name, ShmOptions::default(), move |req| {
        count.fetch_add(1, Ordering::Relaxed);
        req.iter().rev().map(|b| b.wrapping_add(1)).collect()
    });

    const THREADS: usize = 16;
    const CALLS: usize = 200;
    let started = Instant::now();
    let workers: Vec<_> = (0..THREADS)
        .map(|t| {
            let name = name.clone();
            std::thread::spawn(move || {
                let client = ShmClient::connect(&name, ShmOptions::default()).expect("connect");
                for i in 0..CALLS {
                    // Mostly small, now and then larger than one frame.
                    let len = if i % 50 == 49 {
                        300_000
                    } else {
                        16 + (t * 37 + i * 11) % 2000
                    };
                    let request = pattern(len, (t * CALLS + i) as u64);
                    let expected: Vec<u8> =
                        request.iter().rev().map(|b| b.wrapping_add(1)).collect();
                    let response = client.call(&request, TIMEOUT).expect("call");
                    assert!(response == expected, "thread {t} call {i}: wrong response");
                }
                CALLS
            })
        })
        .collect();
    let answered: usize = workers.into_iter().map(|w| w.join().expect("worker")).sum();
    let elapsed = started.elapsed();
    assert_eq!(answered, THREADS * CALLS);
    assert_eq!(
        handled.load(Ordering::Relaxed),
        THREADS * CALLS,
        "handler calls"
    );
    println!(
        "16 clients x 200 calls: {:.0} ms, {:.0} calls/s",
        elapsed.as_secs_f64() * 1e3,
        answered as f64 / elapsed.as_secs_f64()
    );
}

/// Group commit's mechanism: requests that are waiting when the server looks form one round;
/// the handler settles the round (here: rewrites every answer) before any answer is sent.
#[test]
fn a_round_is_settled_before_any_of_its_answers_is_sent() {
    let _turn = serial();
    let name = unique_name("rounds");
    let server = ShmServer::bind(&name, ShmOptions::default()).expect("bind");
    const CLIENTS: usize = 6;
    let callers: Vec<_> = (0..CLIENTS)
        .map(|i| {
            let name = name.clone();
            std::thread::spawn(move || {
                let client = ShmClient::connect(&name, ShmOptions::default()).expect("connect");
                client.call(format!("req {i}").as_bytes(), TIMEOUT)
            })
        })
        .collect();
    // Every request is queued before the server looks.
    std::thread::sleep(Duration::from_millis(500));

    struct Rounds {
        handled: usize,
        rounds: Vec<usize>,
        stop: Arc<AtomicBool>,
    }
    impl RoundHandler for Rounds {
        fn handle(&mut self, request: &[u8]) -> Vec<u8> {
            self.handled += 1;
            request.to_vec()
        }
        fn settle(&mut self, answers: &mut [Vec<u8>]) {
            for a in answers.iter_mut() {
                a.splice(0..0, format!("round {}: ", self.rounds.len()).bytes());
            }
            self.rounds.push(std::mem::take(&mut self.handled));
            if self.rounds.iter().sum::<usize>() == CLIENTS {
                self.stop.store(true, Ordering::Relaxed);
            }
        }
    }
    let stop = Arc::new(AtomicBool::new(false));
    let mut h = Rounds {
        handled: 0,
        rounds: Vec::new(),
        stop: Arc::clone(&stop),
    };
    server.serve_rounds(&mut h, &stop).expect("serve");
    assert_eq!(
        h.rounds,
        vec![CLIENTS],
        "one round of all the waiting requests"
    );
    for (i, c) in callers.into_iter().enumerate() {
        let answer = c.join().unwrap().expect("call");
        assert_eq!(
            String::from_utf8(answer).unwrap(),
            format!("round 0: req {i}")
        );
    }
}

#[test]
fn call_without_server_fails_within_timeout() {
    let _turn = serial();
    let name = unique_name("noserver");
    let client = ShmClient::connect(&name, ShmOptions::default()).expect("connect");
    for timeout in [Duration::from_millis(50), Duration::from_millis(500)] {
        let started = Instant::now();
        let err = client.call(b"hello", timeout).unwrap_err();
        let elapsed = started.elapsed();
        assert!(
            matches!(err, ShmError::Unavailable { .. } | ShmError::Timeout { .. }),
            "{err}"
        );
        assert!(
            elapsed < timeout + Duration::from_millis(200),
            "took {elapsed:?}"
        );
    }

    // A server that was bound and stopped is as absent as one that never was.
    {
        let _server = ThreadServer::start(&name, ShmOptions::default(), |r| r.to_vec());
        assert_eq!(client.call(b"x", TIMEOUT).unwrap(), b"x");
    }
    let started = Instant::now();
    let err = client.call(b"x", Duration::from_millis(300)).unwrap_err();
    assert!(
        matches!(err, ShmError::Unavailable { .. } | ShmError::Timeout { .. }),
        "{err}"
    );
    assert!(started.elapsed() < Duration::from_millis(500));
}

#[test]
fn killed_server_errors_then_restart_recovers() {
    let _turn = serial();
    let name = unique_name("kill");
    let server = ChildServer::start(&name, "echo");
    let client = Arc::new(ShmClient::connect(&name, ShmOptions::default()).expect("connect"));
    assert_eq!(client.call(b"before", TIMEOUT).unwrap(), b"before");

    // An idle server sleeps: well under 1% of a core.
    let before = cpu_ns(server.pid());
    std::thread::sleep(Duration::from_secs(1));
    let idle = (cpu_ns(server.pid()) - before) as f64 / 1e9 * 100.0;
    println!("idle server: {idle:.2}% of a core over 1 s");
    assert!(idle < 1.0, "idle server used {idle:.2}% CPU");

    // Calls keep going (4 MiB, several frames each) while the server is killed.
    let call_timeout = Duration::from_secs(2);
    let running = Arc::new(AtomicBool::new(true));
    let caller = {
        let client = Arc::clone(&client);
        let running = Arc::clone(&running);
        std::thread::spawn(move || {
            let request = pattern(4 << 20, 99);
            let mut ok = 0;
            while running.load(Ordering::Relaxed) {
                let started = Instant::now();
                match client.call(&request, call_timeout) {
                    Ok(response) => {
                        assert!(response == request, "wrong echo");
                        ok += 1;
                    }
                    Err(e) => return (ok, Some((e, started.elapsed()))),
                }
            }
            (ok, None)
        })
    };
    std::thread::sleep(Duration::from_millis(300));
    server.kill();
    let killed_at = Instant::now();
    let (ok, failure) = caller.join().expect("caller");
    running.store(false, Ordering::Relaxed);
    let (err, took) = failure.expect("a call failed after the kill");
    println!(
        "{ok} calls before SIGKILL; the in-flight call failed after {took:?} \
         ({:?} after the kill): {err}",
        killed_at.elapsed()
    );
    assert!(ok > 0, "no call completed before the kill");
    assert!(
        matches!(err, ShmError::Unavailable { .. } | ShmError::Timeout { .. }),
        "{err}"
    );
    assert!(took < call_timeout + Duration::from_millis(200), "{took:?}");

    // The next call fails fast too.
    let started = Instant::now();
    let err = client.call(b"after", call_timeout).unwrap_err();
    assert!(
        matches!(err, ShmError::Unavailable { .. } | ShmError::Timeout { .. }),
        "{err}"
    );
    assert!(started.elapsed() < call_timeout + Duration::from_millis(200));

    // Restarted under the same name, the server is used by the same client.
    let _server = ChildServer::start(&name, "echo");
    let request = pattern(3 << 20, 7);
    assert!(client.call(&request, TIMEOUT).expect("call after restart") == request);
    assert_eq!(client.call(b"small", TIMEOUT).unwrap(), b"small");
}

#[test]
fn latency_and_throughput() {
    let _turn = serial();
    // Round trips of 64 bytes, with the default spin and with pure event-based waiting.
    for spin_us in [50u64, 0] {
        let name = unique_name("perf");
        let _echo = ChildServer::start_with(&name, &["echo", &spin_us.to_string()]);
        let opts = ShmOptions {
            spin: Duration::from_micros(spin_us),
            ..ShmOptions::default()
        };
        let client = ShmClient::connect(&name, opts).expect("connect");
        let request = pattern(64, 1);
        for _ in 0..500 {
            assert_eq!(client.call(&request, TIMEOUT).unwrap().len(), 64);
        }
        let mut samples: Vec<Duration> = (0..5000)
            .map(|_| {
                let started = Instant::now();
                let response = client.call(&request, TIMEOUT).unwrap();
                let took = started.elapsed();
                assert!(response == request);
                took
            })
            .collect();
        samples.sort();
        let p50 = samples[samples.len() / 2];
        let p99 = samples[samples.len() * 99 / 100];
        println!(
            "64-byte round trip between processes, spin {spin_us} µs: p50 {p50:?}, p99 {p99:?}"
        );
        assert!(p50 < Duration::from_millis(5));
    }

    let name = unique_name("perf-ack");
    let _ack = ChildServer::start(&name, "ack");
    let client = ShmClient::connect(&name, ShmOptions::default()).expect("connect");
    for (len, total) in [(32 << 10, 256 << 20), (1 << 20, 512 << 20)] {
        let request = pattern(len, len as u64);
        let expected = (len as u64).to_le_bytes();
        for _ in 0..20 {
            assert_eq!(client.call(&request, TIMEOUT).unwrap(), expected);
        }
        let calls = total / len;
        let started = Instant::now();
        for _ in 0..calls {
            assert_eq!(client.call(&request, TIMEOUT).unwrap(), expected);
        }
        let secs = started.elapsed().as_secs_f64();
        println!(
            "{} KiB requests, 8-byte acks: {:.0} MB/s ({:.1} µs per call)",
            len >> 10,
            (calls * len) as f64 / secs / 1e6,
            secs * 1e6 / calls as f64
        );
    }

    // Echo of a large payload (data both ways).
    let name = unique_name("perf-echo");
    let _big = ChildServer::start(&name, "echo");
    let client = ShmClient::connect(&name, ShmOptions::default()).expect("connect");
    let request = pattern(8 << 20, 3);
    client.call(&request, TIMEOUT).unwrap();
    let started = Instant::now();
    for _ in 0..10 {
        assert!(client.call(&request, TIMEOUT).unwrap() == request);
    }
    let secs = started.elapsed().as_secs_f64();
    println!(
        "8 MiB echo: {:.1} ms per call, {:.0} MB/s each way",
        secs * 100.0,
        (10 * request.len()) as f64 / secs / 1e6
    );
}
