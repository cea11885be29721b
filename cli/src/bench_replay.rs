//! `maxent bench replay`: insert and sample throughput and latency of the replay service over
//! shared memory, gRPC on loopback TCP and gRPC on the server's Unix socket (`uds`), and the
//! time to snapshot a 1M-transition table while inserts continue. The service runs in this process on its own threads (a real gRPC server
//! and a real iceoryx2 endpoint); clients are threads with their own connections.

use crate::bench::percentile;
use anyhow::{anyhow, Result};
use maxent_core::batch::{Batch, BatchSpec, Transition};
use maxent_proto::client::ReplayClient;
use maxent_replay::config::{ReplayConfig, TableConfig};
use maxent_replay::server::{self, ServerOptions};
use maxent_replay::service::Replay;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct ReplayBenchArgs {
    /// Print one JSON line per measurement.
    #[arg(long)]
    pub json: bool,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
    /// Transitions per insert call.
    #[arg(long, default_value_t = 1024)]
    pub insert_batch: usize,
    /// Transitions per sample call.
    #[arg(long, default_value_t = 256)]
    pub sample_batch: usize,
    /// Table size for the sampling and snapshot measurements.
    #[arg(long, default_value_t = 1_000_000)]
    pub table_size: usize,
    /// Writer counts to measure.
    #[arg(long, value_delimiter = ',', default_value = "1,4,16")]
    pub writers: Vec<usize>,
    /// fsync the log before each ack (turning it off measures the service without the disk).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub sync: bool,
}

/// `n` Pendulum-shaped transitions of one actor, numbered from `from`, in episodes of 200 steps
/// (truncated, as Pendulum-v1's time limit ends them), as an actor's insert carries them.
fn pendulum_batch(from: u64, n: usize) -> Batch {
    let mut b = Batch::with_capacity(
        BatchSpec {
            obs_dim: 3,
            act_dim: 1,
        },
        n,
    );
    for k in 0..n as u64 {
        let x = (from + k) as f32;
        b.push(&Transition {
            obs: vec![x.cos(), x.sin(), 0.1],
            action: vec![0.5],
            reward: -1.0,
            next_obs: vec![x.cos(), x.sin(), 0.2],
            terminated: false,
            truncated: (from + k) % 200 == 199,
            actor_id: 0,
            episode_id: (from + k) / 200,
            policy_version: 0,
        });
    }
    b
}

struct Measured {
    transitions: usize,
    seconds: f64,
    latencies_us: Vec<f64>,
}

fn report(
    a: &ReplayBenchArgs,
    transport: &str,
    op: &str,
    writers: usize,
    m: Measured,
    extra: serde_json::Value,
) {
    let mut l = m.latencies_us;
    l.sort_by(|x, y| x.total_cmp(y));
    let tps = m.transitions as f64 / m.seconds;
    let (p50, p99) = (percentile(&l, 0.5), percentile(&l, 0.99));
    if a.json {
        let mut v = serde_json::json!({
            "transport": transport, "op": op, "writers": writers,
            "transitions_per_s": tps, "p50_us": p50, "p99_us": p99, "calls": l.len(),
        });
        if let (Some(o), Some(e)) = (v.as_object_mut(), extra.as_object()) {
            o.extend(e.clone());
        }
        println!("{v}");
    } else {
        println!(
            "{transport:5} {op:8} writers {writers:2}: {:>10.0} transitions/s, p50 {p50:8.0} µs, p99 {p99:8.0} µs ({} calls) {extra}",
            tps,
            l.len()
        );
    }
}

/// `writers` threads inserting into `url` for `seconds`.
fn insert_load(url: &str, writers: usize, batch: usize, seconds: f64) -> Result<Measured> {
    let stop = Arc::new(AtomicBool::new(false));
    let start = Instant::now();
    let handles: Vec<_> = (0..writers)
        .map(|w| {
            let url = url.to_string();
            let stop = stop.clone();
            std::thread::spawn(move || -> Result<(usize, Vec<f64>)> {
                let mut c = ReplayClient::connect(&url)?;
                let b = pendulum_batch(w as u64 * 1_000_000, batch);
                let (mut n, mut lat) = (0, Vec::new());
                while !stop.load(Ordering::Relaxed) {
                    let t = Instant::now();
                    c.insert("replay", &b, Duration::from_secs(10))?;
                    lat.push(t.elapsed().as_secs_f64() * 1e6);
                    n += batch;
                }
                Ok((n, lat))
            })
        })
        .collect();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    stop.store(true, Ordering::Relaxed);
    let mut m = Measured {
        transitions: 0,
        seconds: 0.0,
        latencies_us: Vec::new(),
    };
    for h in handles {
        let (n, lat) = h.join().map_err(|_| anyhow!("writer panicked"))??;
        m.transitions += n;
        m.latencies_us.extend(lat);
    }
    m.seconds = start.elapsed().as_secs_f64();
    Ok(m)
}

fn sample_load(url: &str, batch: usize, seconds: f64) -> Result<Measured> {
    let mut c = ReplayClient::connect(url)?;
    let start = Instant::now();
    let mut m = Measured {
        transitions: 0,
        seconds: 0.0,
        latencies_us: Vec::new(),
    };
    while start.elapsed().as_secs_f64() < seconds {
        let t = Instant::now();
        let s = c.sample("replay", batch, Duration::from_secs(10))?;
        m.latencies_us.push(t.elapsed().as_secs_f64() * 1e6);
        m.transitions += s.batch.len();
    }
    m.seconds = start.elapsed().as_secs_f64();
    Ok(m)
}

pub fn run(a: ReplayBenchArgs) -> Result<()> {
    let dir = std::env::temp_dir().join(format!("maxent-bench-replay-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut t = TableConfig::new("replay", 3, 1);
    t.capacity = a.table_size.max(a.insert_batch * 64);
    let mut cfg = ReplayConfig::single(t);
    cfg.sync = a.sync;
    cfg.snapshot_every_s = 0;
    let (replay, _) = Replay::open(cfg, &dir).map_err(|e| anyhow!("{e}"))?;
    let replay = Arc::new(replay);
    let port = crate::bench::free_port()?;
    let shm = format!("bench-replay-{}", std::process::id());
    let sock = dir.join("replay.sock");
    let opts = ServerOptions {
        listen: format!("127.0.0.1:{port}").parse()?,
        metrics: None,
        shm: Some(shm.clone()),
        snapshot_every: None,
        uds: Some(sock.clone()),
    };
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let r2 = replay.clone();
    let server = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .expect("runtime");
        rt.block_on(server::run(r2, opts, async {
            let _ = stop_rx.await;
        }))
        .map_err(|e| e.to_string())
    });
    let urls = [
        ("shm", format!("shm://{shm}")),
        ("grpc", format!("http://127.0.0.1:{port}")),
        ("uds", format!("unix:{}", sock.display())),
    ];
    // Wait until both endpoints answer.
    for (_, url) in &urls {
        let mut c = ReplayClient::connect(url)?;
        let t0 = Instant::now();
        while c.info(Duration::from_millis(500)).is_err() {
            if t0.elapsed() > Duration::from_secs(10) {
                return Err(anyhow!("{url} did not come up"));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    for (transport, url) in &urls {
        for &w in &a.writers {
            let m = insert_load(url, w, a.insert_batch, a.seconds)?;
            report(
                &a,
                transport,
                "insert",
                w,
                m,
                serde_json::json!({"batch": a.insert_batch, "sync": a.sync}),
            );
        }
    }
    // Fill to the table size, then sample.
    {
        let mut c = ReplayClient::connect(&urls[1].1)?;
        let b = pendulum_batch(0, 8192);
        let size = |c: &mut ReplayClient| -> Result<u64> {
            Ok(c.info(Duration::from_secs(5))?.tables[0].size)
        };
        while (size(&mut c)? as usize) < a.table_size {
            c.insert("replay", &b, Duration::from_secs(30))?;
        }
    }
    for (transport, url) in &urls {
        let m = sample_load(url, a.sample_batch, a.seconds)?;
        report(
            &a,
            transport,
            "sample",
            1,
            m,
            serde_json::json!({"batch": a.sample_batch, "table_size": a.table_size}),
        );
    }
    // A snapshot of the full table while one writer keeps inserting.
    {
        let stop = Arc::new(AtomicBool::new(false));
        let s2 = stop.clone();
        let url = urls[1].1.clone();
        let writer = std::thread::spawn(move || -> Result<usize> {
            let mut c = ReplayClient::connect(&url)?;
            let b = pendulum_batch(0, a.insert_batch);
            let mut n = 0;
            while !s2.load(Ordering::Relaxed) {
                c.insert("replay", &b, Duration::from_secs(10))?;
                n += b.len();
            }
            Ok(n)
        });
        std::thread::sleep(Duration::from_millis(300));
        let t = Instant::now();
        replay.checkpoint(true).map_err(|e| anyhow!("{e}"))?;
        let snap_s = t.elapsed().as_secs_f64();
        stop.store(true, Ordering::Relaxed);
        let inserted = writer.join().map_err(|_| anyhow!("writer panicked"))??;
        let line = serde_json::json!({
            "transport": "grpc", "op": "snapshot", "writers": 1, "table_size": a.table_size,
            "snapshot_s": snap_s, "inserted_during_run": inserted,
        });
        if a.json {
            println!("{line}");
        } else {
            println!(
                "snapshot of {} transitions: {snap_s:.2} s while a writer inserted {inserted}",
                a.table_size
            );
        }
    }
    let _ = stop_tx.send(());
    server
        .join()
        .map_err(|_| anyhow!("server thread panicked"))?
        .map_err(|e| anyhow!(e))?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
