//! The one metrics layer of every maxent process (replay, learner, actor, reward learner): a
//! [`prometheus_client`] registry holding the process's constant labels, and a small HTTP
//! endpoint that serves it for Prometheus to scrape.
//!
//! `prometheus-client` is the Prometheus project's own Rust client: registries are values (no
//! global recorder, so several processes can run in one test binary, each with its own), metric
//! types are typed, and its encoder writes the OpenMetrics text format with label values and help
//! texts escaped. (The `metrics` crate with its Prometheus exporter needs a process-global
//! recorder and brings an HTTP stack of its own; neither fits in-process tests of several
//! processes.)
//!
//! ```no_run
//! let m = maxent_proto::metrics::Metrics::with_labels(&[("actor_id", "3")]);
//! let steps = m.counter("maxent_actor_env_steps_total", "Env steps taken.");
//! steps.inc_by(8);
//! let addr = m.serve("127.0.0.1:0".parse().unwrap()).unwrap();
//! ```
//!
//! Handles are cheap clones sharing one value; updating one is an atomic operation. Values that
//! are cheaper to read when scraped (a replay table's size) are set by a hook that runs before
//! every render ([`Metrics::on_scrape`]).

use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::family::Family;
use prometheus_client::registry::Registry;
use std::borrow::Cow;
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// A monotonically rising count. Its exposed name ends in `_total`.
pub type Counter = prometheus_client::metrics::counter::Counter<u64>;
/// A value that goes up and down.
pub type Gauge = prometheus_client::metrics::gauge::Gauge<f64, AtomicU64>;
/// Observations counted in buckets, with their sum and count.
pub type Histogram = prometheus_client::metrics::histogram::Histogram;
/// Label sets for metric families: `[("table", "replay")]`.
pub type Labels = Vec<(String, String)>;
/// A gauge per label set (e.g. one per replay table).
pub type GaugeFamily = Family<Labels, Gauge>;
/// A counter per label set.
pub type CounterFamily = Family<Labels, Counter>;

/// The content type of [`Metrics::render`]'s output.
pub const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

type Hook = Box<dyn Fn() + Send + Sync>;

/// A process's metrics. Clones share the registry.
#[derive(Clone)]
pub struct Metrics {
    registry: Arc<Mutex<Registry>>,
    hooks: Arc<Mutex<Vec<Hook>>>,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for Metrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Metrics").finish_non_exhaustive()
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Metrics {
    /// An empty registry without constant labels.
    pub fn new() -> Self {
        Self::from_registry(Registry::default())
    }

    /// An empty registry whose every sample carries `labels` (e.g. the actor's id).
    pub fn with_labels(labels: &[(&str, &str)]) -> Self {
        let labels: Vec<(Cow<'static, str>, Cow<'static, str>)> = labels
            .iter()
            .map(|(k, v)| (Cow::Owned(k.to_string()), Cow::Owned(v.to_string())))
            .collect();
        Self::from_registry(Registry::with_labels(labels.into_iter()))
    }

    fn from_registry(registry: Registry) -> Self {
        Self {
            registry: Arc::new(Mutex::new(registry)),
            hooks: Arc::default(),
        }
    }

    /// Registers a counter. `name` may end in `_total` (the exposed name always does).
    pub fn counter(&self, name: &str, help: &str) -> Counter {
        let c = Counter::default();
        let base = name.strip_suffix("_total").unwrap_or(name);
        lock(&self.registry).register(base, help, c.clone());
        c
    }

    /// Registers a gauge.
    pub fn gauge(&self, name: &str, help: &str) -> Gauge {
        let g = Gauge::default();
        lock(&self.registry).register(name, help, g.clone());
        g
    }

    /// Registers a histogram with these bucket upper bounds (`+Inf` is added).
    pub fn histogram(&self, name: &str, help: &str, buckets: &[f64]) -> Histogram {
        let h = Histogram::new(buckets.iter().copied());
        lock(&self.registry).register(name, help, h.clone());
        h
    }

    /// Registers a family of gauges, one per label set.
    pub fn gauge_family(&self, name: &str, help: &str) -> GaugeFamily {
        let f = GaugeFamily::default();
        lock(&self.registry).register(name, help, f.clone());
        f
    }

    /// Registers a family of counters, one per label set.
    pub fn counter_family(&self, name: &str, help: &str) -> CounterFamily {
        let f = CounterFamily::default();
        let base = name.strip_suffix("_total").unwrap_or(name);
        lock(&self.registry).register(base, help, f.clone());
        f
    }

    /// Runs `hook` before every [`Metrics::render`] (to set values read at scrape time).
    pub fn on_scrape(&self, hook: impl Fn() + Send + Sync + 'static) {
        lock(&self.hooks).push(Box::new(hook));
    }

    /// Every metric in the OpenMetrics text format.
    pub fn render(&self) -> String {
        for h in lock(&self.hooks).iter() {
            h();
        }
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = encode(&mut out, &lock(&self.registry));
        out
    }

    /// Binds `addr` and answers `GET /metrics` (and `GET /`) with [`Metrics::render`] from a
    /// background thread for as long as the process runs. Returns the bound address, so port 0
    /// picks a free one.
    pub fn serve(&self, addr: SocketAddr) -> io::Result<SocketAddr> {
        let listener = TcpListener::bind(addr)?;
        let bound = listener.local_addr()?;
        let metrics = self.clone();
        std::thread::Builder::new()
            .name("metrics-http".into())
            .spawn(move || {
                for conn in listener.incoming() {
                    match conn {
                        Ok(stream) => {
                            if let Err(e) = answer(stream, &metrics) {
                                tracing::debug!("metrics request: {e}");
                            }
                        }
                        Err(e) => {
                            // e.g. out of file descriptors: wait rather than spin.
                            tracing::debug!("metrics accept: {e}");
                            std::thread::sleep(Duration::from_millis(100));
                        }
                    }
                }
            })?;
        Ok(bound)
    }
}

/// Reads one request head (bounded in size and time) and writes one response.
fn answer(mut stream: TcpStream, metrics: &Metrics) -> io::Result<()> {
    const MAX_HEAD: usize = 16 * 1024;
    stream.set_read_timeout(Some(Duration::from_secs(5)))?;
    stream.set_write_timeout(Some(Duration::from_secs(5)))?;
    let mut head = Vec::with_capacity(512);
    let mut buf = [0u8; 1024];
    while !head.windows(4).any(|w| w == b"\r\n\r\n") && !head.windows(2).any(|w| w == b"\n\n") {
        let n = stream.read(&mut buf)?;
        if n == 0 {
            break;
        }
        head.extend_from_slice(&buf[..n]);
        if head.len() > MAX_HEAD {
            return respond(
                &mut stream,
                "431 Request Header Fields Too Large",
                "text/plain",
                "",
            );
        }
    }
    let mut words = head.split(|&b| b == b' ');
    let (method, path) = (words.next().unwrap_or_default(), words.next());
    let path = path.unwrap_or_default();
    let path = path.split(|&b| b == b'?').next().unwrap_or_default();
    match (method, path) {
        (b"GET", b"/metrics" | b"/") => {
            respond(&mut stream, "200 OK", CONTENT_TYPE, &metrics.render())
        }
        (b"GET", _) => respond(&mut stream, "404 Not Found", "text/plain", "GET /metrics\n"),
        _ => respond(
            &mut stream,
            "405 Method Not Allowed",
            "text/plain",
            "GET only\n",
        ),
    }
}

fn respond(stream: &mut TcpStream, status: &str, content_type: &str, body: &str) -> io::Result<()> {
    let head = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes())?;
    stream.write_all(body.as_bytes())?;
    stream.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_openmetrics_with_escaped_labels() {
        let m = Metrics::with_labels(&[("actor_id", "a\"b\\c\nd")]);
        let c = m.counter("maxent_test_steps_total", "Steps taken.");
        let g = m.gauge("maxent_test_return", "Last return.");
        let h = m.histogram("maxent_test_lag", "Lag.", &[1.0, 10.0]);
        c.inc_by(3);
        g.set(-1.5);
        h.observe(0.5);
        h.observe(5.0);
        let fam = m.gauge_family("maxent_test_size", "Size per table.");
        fam.get_or_create(&vec![("table".into(), "replay".into())])
            .set(7.0);
        let text = m.render();
        let labels = r#"actor_id="a\"b\\c\nd""#;
        assert!(
            text.contains(&format!("maxent_test_steps_total{{{labels}}} 3")),
            "{text}"
        );
        assert!(text.contains("# TYPE maxent_test_steps counter"), "{text}");
        assert!(
            text.contains(&format!("maxent_test_return{{{labels}}} -1.5")),
            "{text}"
        );
        assert!(text.contains(r#"le="10.0""#), "{text}");
        assert!(text.contains("maxent_test_lag_count{"), "{text}");
        assert!(text.contains(r#"table="replay""#), "{text}");
        assert!(text.trim_end().ends_with("# EOF"), "{text}");
    }

    #[test]
    fn scrape_hooks_run_before_rendering() {
        let m = Metrics::new();
        let g = m.gauge("maxent_test_value", "A value read at scrape time.");
        let n = Arc::new(AtomicU64::new(0));
        let (g2, n2) = (g.clone(), n.clone());
        m.on_scrape(move || {
            let v = n2.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
            g2.set(v as f64);
        });
        assert!(m.render().contains("maxent_test_value 1.0"));
        assert!(m.render().contains("maxent_test_value 2.0"));
    }

    #[test]
    fn serves_over_http() {
        let m = Metrics::new();
        m.counter("maxent_test_hits_total", "Hits.").inc();
        let addr = m.serve("127.0.0.1:0".parse().unwrap()).unwrap();
        let get = |path: &str| {
            let mut s = TcpStream::connect(addr).unwrap();
            write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
            let mut out = String::new();
            s.read_to_string(&mut out).unwrap();
            out
        };
        let ok = get("/metrics");
        assert!(ok.starts_with("HTTP/1.1 200 OK"), "{ok}");
        assert!(ok.contains(CONTENT_TYPE), "{ok}");
        assert!(ok.contains("maxent_test_hits_total 1"), "{ok}");
        assert!(get("/nope").starts_with("HTTP/1.1 404"));
        let mut s = TcpStream::connect(addr).unwrap();
        write!(s, "POST /metrics HTTP/1.1\r\n\r\n").unwrap();
        let mut out = String::new();
        s.read_to_string(&mut out).unwrap();
        assert!(out.starts_with("HTTP/1.1 405"), "{out}");
    }
}
