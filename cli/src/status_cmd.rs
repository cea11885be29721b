//! `maxent status`: asks the replay service and the learner what they are doing (their `Info`
//! RPCs) and prints it, one block per process, or one JSON object with `--json`. A process that
//! does not answer gets an error line (an `"error"` field in JSON), and the command exits
//! non-zero when any did not answer.

use anyhow::{bail, Result};
use maxent_proto::client::{ClientError, ReplayClient};
use maxent_proto::v1::{InfoResponse, LearnerInfo, TableInfo};
use maxent_proto::weights_grpc::{Code, GrpcError, LearnerClient};
use serde_json::{json, Value};
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct StatusArgs {
    /// Replay service URL: http://HOST:PORT or shm://NAME (`maxent replay`'s default --listen).
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub replay: String,
    /// Learner URL: http://HOST:PORT (`maxent learner`'s default --listen).
    #[arg(long, default_value = "http://127.0.0.1:7071")]
    pub learner: String,
    /// How long to wait for each process to answer, in milliseconds.
    #[arg(long, default_value_t = 2000)]
    pub timeout_ms: u64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The replay service's info, or a line saying why there is none.
fn replay_info(url: &str, timeout: Duration) -> Result<InfoResponse, String> {
    ReplayClient::connect(url)
        .and_then(|mut c| c.info(timeout))
        .map_err(|e| match e {
            ClientError::Unavailable { reason, .. } => format!("unreachable: {reason}"),
            ClientError::Status {
                code: Code::Unavailable,
                message,
            } => format!("unreachable: {message}"),
            e => format!("error: {e}"),
        })
}

/// The learner's info, or a line saying why there is none.
fn learner_info(url: &str, timeout: Duration) -> Result<LearnerInfo, String> {
    LearnerClient::connect(url)
        .and_then(|mut c| c.info(timeout))
        .map_err(|e| match e {
            GrpcError::Unavailable { reason, .. } => format!("unreachable: {reason}"),
            e => format!("error: {e}"),
        })
}

pub fn run(a: StatusArgs) -> Result<()> {
    let timeout = Duration::from_millis(a.timeout_ms.max(1));
    let replay = replay_info(&a.replay, timeout);
    let learner = learner_info(&a.learner, timeout);
    let down = usize::from(replay.is_err()) + usize::from(learner.is_err());
    if a.json {
        let entry = |url: &str, r: Result<Value, String>| match r {
            Ok(info) => json!({"url": url, "ok": true, "info": info}),
            Err(e) => json!({"url": url, "ok": false, "error": e}),
        };
        let out = json!({
            "replay": entry(&a.replay, replay.as_ref().map(replay_json).map_err(Clone::clone)),
            "learner": entry(&a.learner, learner.as_ref().map(learner_json).map_err(Clone::clone)),
        });
        println!("{out}");
    } else {
        match &replay {
            Ok(info) => print!("{}", replay_text(&a.replay, info)),
            Err(e) => println!("replay   {}: {e}", a.replay),
        }
        match &learner {
            Ok(info) => print!("{}", learner_text(&a.learner, info)),
            Err(e) => println!("learner  {}: {e}", a.learner),
        }
    }
    if down > 0 {
        bail!("{down} of 2 processes did not answer");
    }
    Ok(())
}

/// The sampler field is the replay's JSON description of its sampler; keep it as JSON.
fn sampler_json(s: &str) -> Value {
    serde_json::from_str(s).unwrap_or_else(|_| Value::String(s.to_string()))
}

/// `uniform`, `fifo`, `prioritized(alpha=0.6, beta=0.4, eps=0.000001)`.
fn sampler_text(s: &str) -> String {
    match sampler_json(s) {
        Value::Object(m) => {
            let kind = m
                .get("kind")
                .and_then(Value::as_str)
                .unwrap_or("?")
                .to_string();
            let rest: Vec<String> = m
                .iter()
                .filter(|(k, _)| k.as_str() != "kind")
                .map(|(k, v)| format!("{k}={v}"))
                .collect();
            if rest.is_empty() {
                kind
            } else {
                format!("{kind}({})", rest.join(", "))
            }
        }
        Value::String(s) => s,
        v => v.to_string(),
    }
}

fn table_json(t: &TableInfo) -> Value {
    let limiter = t.limiter.as_ref().map(|l| {
        json!({
            "min_size_to_sample": l.min_size_to_sample,
            "samples_per_insert": l.samples_per_insert,
            "min_diff": l.min_diff,
            "max_diff": l.max_diff,
            "current_diff": l.current_diff,
            "insert_waits": l.insert_waits,
            "sample_waits": l.sample_waits,
            "timeouts": l.timeouts,
        })
    });
    json!({
        "name": t.name, "obs_dim": t.obs_dim, "act_dim": t.act_dim,
        "capacity": t.capacity, "size": t.size, "inserted": t.inserted, "sampled": t.sampled,
        "sampler": sampler_json(&t.sampler), "limiter": limiter,
    })
}

fn replay_json(i: &InfoResponse) -> Value {
    json!({
        "tables": i.tables.iter().map(table_json).collect::<Vec<_>>(),
        "wal_seq": i.wal_seq,
        "last_snapshot_seq": i.last_snapshot_seq,
    })
}

fn learner_json(i: &LearnerInfo) -> Value {
    json!({
        "env": i.env, "state": maxent_learner::server::state::name_of(i), "updates": i.updates,
        "target_updates": i.target_updates, "updates_per_s": i.updates_per_s,
        "policy_version": i.policy_version, "last_eval_return": i.last_eval_return,
        "policy_lag_mean": i.policy_lag_mean, "env_steps_sampled": i.env_steps_sampled,
        "uptime_s": i.uptime_s, "pid": i.pid,
    })
}

fn replay_text(url: &str, i: &InfoResponse) -> String {
    let mut s = format!(
        "replay   {url}: {} table(s), wal seq {}, last snapshot at seq {}\n",
        i.tables.len(),
        i.wal_seq,
        i.last_snapshot_seq
    );
    for t in &i.tables {
        s += &format!(
            "  table {:?}: {} / {} held (obs {}, act {}), {} inserted, {} sampled, sampler {}\n",
            t.name,
            t.size,
            t.capacity,
            t.obs_dim,
            t.act_dim,
            t.inserted,
            t.sampled,
            sampler_text(&t.sampler)
        );
        if let Some(l) = &t.limiter {
            let ratio = if l.samples_per_insert > 0.0 {
                format!(
                    ", {} samples/insert (diff {:.1} in [{:.1}, {:.1}])",
                    l.samples_per_insert, l.current_diff, l.min_diff, l.max_diff
                )
            } else {
                String::new()
            };
            let can_sample = if t.size >= l.min_size_to_sample {
                ""
            } else {
                " — below min size, sampling blocked"
            };
            s += &format!(
                "    limiter: min size {}{ratio}; waits: {} insert, {} sample, {} timed out{can_sample}\n",
                l.min_size_to_sample, l.insert_waits, l.sample_waits, l.timeouts
            );
        }
    }
    s
}

fn learner_text(url: &str, i: &LearnerInfo) -> String {
    let target = if i.target_updates > 0 {
        format!(" / {}", i.target_updates)
    } else {
        String::new()
    };
    let eval = match i.last_eval_return {
        Some(r) => format!("{r:.1}"),
        None => "none yet".into(),
    };
    format!(
        "learner  {url}: {} on {} (pid {}, up {:.0} s)\n  \
         {}{target} updates ({:.1}/s), policy version {}, mean policy lag {:.1}, \
         {} env steps sampled, last eval return {eval}\n",
        maxent_learner::server::state::name_of(i),
        i.env,
        i.pid,
        i.uptime_s,
        i.updates,
        i.updates_per_s,
        i.policy_version,
        i.policy_lag_mean,
        i.env_steps_sampled,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_live_learner_and_a_missing_replay() {
        let spec = maxent_proto::weights_grpc::policy_spec(
            "Pendulum-v1",
            &maxent_core::space::Space::uniform_box(3, -1.0, 1.0),
            &maxent_core::space::Space::uniform_box(1, -2.0, 2.0),
        );
        let server =
            maxent_learner::server::LearnerServer::start("127.0.0.1:0".parse().unwrap(), spec)
                .unwrap();
        server.set_state(maxent_learner::server::state::TRAINING);
        let t = Duration::from_secs(2);
        let i = learner_info(&server.url(), t).unwrap();
        assert_eq!(
            (i.env.as_str(), maxent_learner::server::state::name_of(&i)),
            ("Pendulum-v1", "training")
        );
        let text = learner_text(&server.url(), &i);
        assert!(text.contains("training on Pendulum-v1"), "{text}");
        let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let url = format!("http://{}", closed.local_addr().unwrap());
        drop(closed);
        let e = replay_info(&url, t).unwrap_err();
        assert!(e.starts_with("unreachable: "), "{e}");
        server.shutdown();
        let e = learner_info(&server.url(), t).unwrap_err();
        assert!(e.starts_with("unreachable: "), "{e}");
    }

    #[test]
    fn samplers_print_compactly() {
        assert_eq!(sampler_text(r#"{"kind":"uniform"}"#), "uniform");
        assert_eq!(
            sampler_text(r#"{"kind":"prioritized","alpha":0.6,"beta":0.4,"eps":1e-6}"#),
            "prioritized(alpha=0.6, beta=0.4, eps=1e-6)"
        );
        assert_eq!(sampler_text("weird"), "weird");
    }

    #[test]
    fn learner_text_says_what_it_does() {
        let i = LearnerInfo {
            env: "Pendulum-v1".into(),
            state: maxent_learner::server::state::TRAINING.into(),
            updates: 10,
            target_updates: 20,
            last_eval_return: Some(-150.0),
            ..LearnerInfo::default()
        };
        let t = learner_text("http://x:1", &i);
        assert!(t.contains("training on Pendulum-v1"), "{t}");
        assert!(t.contains("10 / 20 updates"), "{t}");
        assert!(t.contains("-150.0"), "{t}");
        let j = learner_json(&i);
        assert_eq!(j["last_eval_return"], json!(-150.0));
        assert_eq!(
            learner_json(&LearnerInfo::default())["last_eval_return"],
            Value::Null
        );
    }
}
