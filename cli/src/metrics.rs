//! A minimal Prometheus metrics registry for the actor and learner processes: counters, gauges
//! and histograms, rendered in the text exposition format (version 0.0.4) and served over plain
//! HTTP from a background thread.
//!
//! ```text
//! let reg = Registry::with_labels(&[("actor_id", "3")]);
//! let steps = reg.counter("maxent_actor_env_steps_total", "Env steps taken.");
//! steps.inc_by(8);
//! let addr = metrics::serve("0.0.0.0:9100".parse()?, reg.clone())?;
//! ```
//!
//! Handles are cheap to clone and thread-safe; updating a counter or gauge is one atomic
//! operation. Metric names and label names are chosen by the program, not read from outside, so
//! an invalid one is a bug and panics at registration.

use std::fmt::Write as _;
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// A set of metrics with constant labels shared by all of them. Clones share the metrics.
#[derive(Clone, Default)]
#[allow(dead_code)] // wired into the actor and learner commands by their owner
pub struct Registry {
    inner: Arc<Inner>,
}

#[derive(Default)]
struct Inner {
    /// `name="value"` pairs, already escaped, put on every sample.
    labels: Vec<(String, String)>,
    /// In registration order, which is also the render order.
    metrics: Mutex<Vec<Entry>>,
}

struct Entry {
    name: String,
    help: String,
    kind: Kind,
}

#[derive(Clone)]
enum Kind {
    Counter(Counter),
    Gauge(Gauge),
    Histogram(Histogram),
}

impl Kind {
    fn type_name(&self) -> &'static str {
        match self {
            Kind::Counter(_) => "counter",
            Kind::Gauge(_) => "gauge",
            Kind::Histogram(_) => "histogram",
        }
    }
}

/// A monotonically increasing count.
#[derive(Clone, Default)]
#[allow(dead_code)]
pub struct Counter(Arc<AtomicU64>);

/// A value that goes up and down (stored as the bits of an f64).
#[derive(Clone, Default)]
#[allow(dead_code)]
pub struct Gauge(Arc<AtomicU64>);

/// Observations counted into buckets by upper bound, with their sum and count.
#[derive(Clone)]
#[allow(dead_code)]
pub struct Histogram(Arc<HistogramInner>);

struct HistogramInner {
    /// Finite upper bounds, ascending; the `+Inf` bucket is implicit.
    bounds: Vec<f64>,
    state: Mutex<HistogramState>,
}

struct HistogramState {
    /// Per-bucket (not cumulative) counts, one more than `bounds` for `+Inf`.
    counts: Vec<u64>,
    sum: f64,
    count: u64,
}

#[allow(dead_code)]
impl Counter {
    pub fn inc(&self) {
        self.inc_by(1);
    }

    pub fn inc_by(&self, n: u64) {
        self.0.fetch_add(n, Ordering::Relaxed);
    }

    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

#[allow(dead_code)]
impl Gauge {
    pub fn set(&self, v: f64) {
        self.0.store(v.to_bits(), Ordering::Relaxed);
    }

    pub fn get(&self) -> f64 {
        f64::from_bits(self.0.load(Ordering::Relaxed))
    }
}

#[allow(dead_code)]
impl Histogram {
    fn new(buckets: &[f64]) -> Self {
        let mut bounds: Vec<f64> = buckets.iter().copied().filter(|b| b.is_finite()).collect();
        bounds.sort_by(f64::total_cmp);
        bounds.dedup();
        let n = bounds.len() + 1;
        Self(Arc::new(HistogramInner {
            bounds,
            state: Mutex::new(HistogramState {
                counts: vec![0; n],
                sum: 0.0,
                count: 0,
            }),
        }))
    }

    /// Counts `v` into the first bucket whose upper bound is at least `v` (NaN goes to `+Inf`).
    pub fn observe(&self, v: f64) {
        self.observe_all([v]);
    }

    /// Counts every value of `vs` under one lock (for a batch's worth of observations).
    pub fn observe_all(&self, vs: impl IntoIterator<Item = f64>) {
        let mut s = lock(&self.0.state);
        for v in vs {
            let i = self.0.bounds.partition_point(|&b| b < v || v.is_nan());
            s.counts[i] += 1;
            s.sum += v;
            s.count += 1;
        }
    }

    /// The number of observations so far.
    pub fn count(&self) -> u64 {
        lock(&self.0.state).count
    }
}

/// Locks ignoring poisoning: the guarded values stay consistent whatever panicked.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn valid_name(s: &str, colons: bool) -> bool {
    let mut chars = s.chars();
    let ok_first = |c: char| c.is_ascii_alphabetic() || c == '_' || (colons && c == ':');
    matches!(chars.next(), Some(c) if ok_first(c))
        && chars.all(|c| ok_first(c) || c.is_ascii_digit())
}

/// A sample value as Prometheus writes it: `+Inf`, `-Inf`, `NaN` or a plain number.
fn fmt_value(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v == f64::INFINITY {
        "+Inf".into()
    } else if v == f64::NEG_INFINITY {
        "-Inf".into()
    } else {
        format!("{v}")
    }
}

fn escape_label_value(s: &str) -> String {
    s.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

fn escape_help(s: &str) -> String {
    s.replace('\\', "\\\\").replace('\n', "\\n")
}

#[allow(dead_code)]
impl Registry {
    /// An empty registry without constant labels.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty registry whose every sample carries `labels` (e.g. `actor_id="3"`).
    ///
    /// Panics on a label name that is not `[a-zA-Z_][a-zA-Z0-9_]*` or is `le`.
    pub fn with_labels(labels: &[(&str, &str)]) -> Self {
        let labels = labels
            .iter()
            .map(|&(k, v)| {
                assert!(
                    valid_name(k, false) && k != "le",
                    "invalid Prometheus label name {k:?}"
                );
                (k.to_string(), escape_label_value(v))
            })
            .collect();
        Self {
            inner: Arc::new(Inner {
                labels,
                metrics: Mutex::default(),
            }),
        }
    }

    /// Registers `kind` under `name`, or returns the metric already registered there.
    fn register(&self, name: &str, help: &str, kind: Kind) -> Kind {
        assert!(
            valid_name(name, true),
            "invalid Prometheus metric name {name:?}"
        );
        let mut metrics = lock(&self.inner.metrics);
        if let Some(e) = metrics.iter().find(|e| e.name == name) {
            assert_eq!(
                e.kind.type_name(),
                kind.type_name(),
                "metric {name} registered twice with different types"
            );
            return e.kind.clone();
        }
        metrics.push(Entry {
            name: name.to_string(),
            help: help.to_string(),
            kind: kind.clone(),
        });
        kind
    }

    /// The counter `name` (registered on first use).
    pub fn counter(&self, name: &str, help: &str) -> Counter {
        match self.register(name, help, Kind::Counter(Counter::default())) {
            Kind::Counter(c) => c,
            _ => unreachable!("register checks the type"),
        }
    }

    /// The gauge `name` (registered on first use; starts at 0).
    pub fn gauge(&self, name: &str, help: &str) -> Gauge {
        match self.register(name, help, Kind::Gauge(Gauge::default())) {
            Kind::Gauge(g) => g,
            _ => unreachable!("register checks the type"),
        }
    }

    /// The histogram `name` with finite upper bounds `buckets` (any order; `+Inf` is added),
    /// registered on first use. A second call with the same name returns the first histogram,
    /// with its buckets.
    pub fn histogram(&self, name: &str, help: &str, buckets: &[f64]) -> Histogram {
        match self.register(name, help, Kind::Histogram(Histogram::new(buckets))) {
            Kind::Histogram(h) => h,
            _ => unreachable!("register checks the type"),
        }
    }

    /// `{const labels,extra}` or nothing when there are no labels at all.
    fn label_set(&self, extra: Option<(&str, &str)>) -> String {
        let mut parts: Vec<String> = self
            .inner
            .labels
            .iter()
            .map(|(k, v)| format!("{k}=\"{v}\""))
            .collect();
        if let Some((k, v)) = extra {
            parts.push(format!("{k}=\"{v}\""));
        }
        if parts.is_empty() {
            String::new()
        } else {
            format!("{{{}}}", parts.join(","))
        }
    }

    /// Every metric in the Prometheus text exposition format, in registration order.
    pub fn render(&self) -> String {
        let metrics = lock(&self.inner.metrics);
        let labels = self.label_set(None);
        let mut out = String::new();
        for e in metrics.iter() {
            let name = &e.name;
            let _ = writeln!(out, "# HELP {name} {}", escape_help(&e.help));
            let _ = writeln!(out, "# TYPE {name} {}", e.kind.type_name());
            match &e.kind {
                Kind::Counter(c) => {
                    let _ = writeln!(out, "{name}{labels} {}", c.get());
                }
                Kind::Gauge(g) => {
                    let _ = writeln!(out, "{name}{labels} {}", fmt_value(g.get()));
                }
                Kind::Histogram(h) => {
                    let s = lock(&h.0.state);
                    let mut cumulative = 0;
                    let les = h.0.bounds.iter().map(|&b| fmt_value(b));
                    for (le, n) in les.chain(["+Inf".to_string()]).zip(&s.counts) {
                        cumulative += n;
                        let l = self.label_set(Some(("le", &le)));
                        let _ = writeln!(out, "{name}_bucket{l} {cumulative}");
                    }
                    let _ = writeln!(out, "{name}_sum{labels} {}", fmt_value(s.sum));
                    let _ = writeln!(out, "{name}_count{labels} {}", s.count);
                }
            }
        }
        out
    }
}

/// Binds `addr` and answers every HTTP GET (any path) with `registry.render()` from a
/// background thread, for as long as the process runs; other methods get 405. Returns the bound
/// address, so port 0 picks a free port.
#[allow(dead_code)]
pub fn serve(addr: SocketAddr, registry: Registry) -> io::Result<SocketAddr> {
    let listener = TcpListener::bind(addr)?;
    let bound = listener.local_addr()?;
    std::thread::Builder::new()
        .name("metrics-http".into())
        .spawn(move || {
            for conn in listener.incoming() {
                match conn {
                    Ok(stream) => {
                        if let Err(e) = answer(stream, &registry) {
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

/// Reads one request head (bounded in size and time) and writes one response.
fn answer(mut stream: TcpStream, registry: &Registry) -> io::Result<()> {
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
            return respond(&mut stream, "431 Request Header Fields Too Large", "", "");
        }
    }
    let method = head.split(|&b| b == b' ').next().unwrap_or_default();
    if method == b"GET" {
        let body = registry.render();
        respond(
            &mut stream,
            "200 OK",
            "text/plain; version=0.0.4; charset=utf-8",
            &body,
        )
    } else {
        respond(
            &mut stream,
            "405 Method Not Allowed",
            "text/plain",
            "GET only\n",
        )
    }
}

fn respond(stream: &mut TcpStream, status: &str, content_type: &str, body: &str) -> io::Result<()> {
    let mut head = format!(
        "HTTP/1.1 {status}\r\nContent-Length: {}\r\nConnection: close\r\n",
        body.len()
    );
    if !content_type.is_empty() {
        let _ = write!(head, "Content-Type: {content_type}\r\n");
    }
    head.push_str("\r\n");
    stream.write_all(head.as_bytes())?;
    stream.write_all(body.as_bytes())?;
    stream.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_is_exact() {
        let reg = Registry::with_labels(&[("actor_id", "3"), ("host", "a\"b")]);
        let c = reg.counter("maxent_env_steps_total", "Env steps taken.");
        let g = reg.gauge("maxent_policy_version", "Version of the policy\nacting.");
        let h = reg.histogram("maxent_ship_seconds", "Time to ship a batch.", &[0.5, 0.1]);
        c.inc_by(40);
        c.inc();
        g.set(7.0);
        h.observe(0.05);
        h.observe(0.25);
        h.observe(3.0);
        // The same name gives the same counter.
        reg.counter("maxent_env_steps_total", "ignored").inc_by(2);
        let want = "\
# HELP maxent_env_steps_total Env steps taken.
# TYPE maxent_env_steps_total counter
maxent_env_steps_total{actor_id=\"3\",host=\"a\\\"b\"} 43
# HELP maxent_policy_version Version of the policy\\nacting.
# TYPE maxent_policy_version gauge
maxent_policy_version{actor_id=\"3\",host=\"a\\\"b\"} 7
# HELP maxent_ship_seconds Time to ship a batch.
# TYPE maxent_ship_seconds histogram
maxent_ship_seconds_bucket{actor_id=\"3\",host=\"a\\\"b\",le=\"0.1\"} 1
maxent_ship_seconds_bucket{actor_id=\"3\",host=\"a\\\"b\",le=\"0.5\"} 2
maxent_ship_seconds_bucket{actor_id=\"3\",host=\"a\\\"b\",le=\"+Inf\"} 3
maxent_ship_seconds_sum{actor_id=\"3\",host=\"a\\\"b\"} 3.3
maxent_ship_seconds_count{actor_id=\"3\",host=\"a\\\"b\"} 3
";
        assert_eq!(reg.render(), want);
    }

    #[test]
    fn render_without_labels() {
        let reg = Registry::new();
        reg.gauge("up", "1 when up.").set(f64::INFINITY);
        reg.histogram("lat", "h", &[1.0]);
        let want = "# HELP up 1 when up.\n# TYPE up gauge\nup +Inf\n\
            # HELP lat h\n# TYPE lat histogram\nlat_bucket{le=\"1\"} 0\n\
            lat_bucket{le=\"+Inf\"} 0\nlat_sum 0\nlat_count 0\n";
        assert_eq!(reg.render(), want);
    }

    #[test]
    fn histogram_buckets_are_cumulative() {
        let reg = Registry::new();
        let h = reg.histogram("x", "x", &[1.0, 2.0, 4.0, 8.0]);
        // The upper bound is inclusive: 1.0 falls in le="1".
        for v in [0.5, 1.0, 1.5, 3.0, 3.5, 5.0, 100.0, f64::NAN] {
            h.observe(v);
        }
        let text = reg.render();
        let buckets: Vec<(String, u64)> = text
            .lines()
            .filter(|l| l.starts_with("x_bucket"))
            .map(|l| {
                let le = l.split('"').nth(1).unwrap().to_string();
                (le, l.rsplit(' ').next().unwrap().parse().unwrap())
            })
            .collect();
        let want = [("1", 2), ("2", 3), ("4", 5), ("8", 6), ("+Inf", 8)];
        let want: Vec<(String, u64)> = want.iter().map(|(l, n)| (l.to_string(), *n)).collect();
        assert_eq!(buckets, want);
        assert!(text.contains("x_count 8\n"), "{text}");
        assert_eq!(h.count(), 8);
    }

    #[test]
    fn serves_over_http() {
        let reg = Registry::with_labels(&[("actor_id", "0")]);
        let c = reg.counter("requests_total", "Requests.");
        let addr = serve("127.0.0.1:0".parse().unwrap(), reg.clone()).unwrap();
        assert_ne!(addr.port(), 0);
        let get = |req: &str| {
            let mut s = TcpStream::connect(addr).unwrap();
            s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
            s.write_all(req.as_bytes()).unwrap();
            let mut resp = String::new();
            s.read_to_string(&mut resp).unwrap();
            resp
        };
        c.inc_by(5);
        let resp = get("GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n");
        let (head, body) = resp.split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("HTTP/1.1 200 OK\r\n"), "{head}");
        assert!(
            head.contains("Content-Type: text/plain; version=0.0.4"),
            "{head}"
        );
        assert!(head.contains(&format!("Content-Length: {}", body.len())));
        assert_eq!(body, reg.render());
        assert!(
            body.contains("requests_total{actor_id=\"0\"} 5\n"),
            "{body}"
        );
        // Any path; the next scrape sees the new value.
        c.inc();
        let resp = get("GET / HTTP/1.0\r\n\r\n");
        assert!(
            resp.contains("requests_total{actor_id=\"0\"} 6\n"),
            "{resp}"
        );
        let resp = get("POST / HTTP/1.1\r\nContent-Length: 0\r\n\r\n");
        assert!(resp.starts_with("HTTP/1.1 405"), "{resp}");
    }

    #[test]
    #[should_panic(expected = "invalid Prometheus metric name")]
    fn bad_names_are_bugs() {
        Registry::new().counter("1bad-name", "");
    }
}
