//! `iob status`: the learner's status service, as a human table, one JSON object, or the
//! one-line progress `iob launch` prints.

use anyhow::{Context, Result};
use iob_proto::v1;
use iob_transport::grpc::{GrpcClientConfig, fetch_status};
use serde_json::{Value, json};

/// The address `iob status` asks by default (`distributed.listen`'s default).
pub const DEFAULT_ADDR: &str = "127.0.0.1:50051";

/// One `Status` call to the learner at `addr` (`token`: `distributed.token`, if set).
pub fn query(addr: &str, token: Option<&str>) -> Result<v1::StatusReply> {
    let mut config = GrpcClientConfig::new(addr);
    config.token = token.filter(|t| !t.is_empty()).map(str::to_owned);
    config.connect_timeout = std::time::Duration::from_secs(2);
    config.request_timeout = std::time::Duration::from_secs(5);
    fetch_status(&config)
        .with_context(|| format!("cannot get the status of the learner at {addr} (is it running?)"))
}

/// The status as one JSON object; `last_eval_success` is `null` before the first evaluation.
pub fn to_json(s: &v1::StatusReply) -> Value {
    let actors: Vec<Value> = s
        .actors
        .iter()
        .map(|a| {
            json!({
                "actor_id": a.actor_id,
                "connected": a.connected,
                "weights_version": a.weights_version,
                "lag": a.lag,
                "env_steps": a.env_steps,
                "episodes": a.episodes,
                "last_seen_ms": a.last_seen_ms,
            })
        })
        .collect();
    json!({
        "env_steps": s.env_steps,
        "updates": s.updates,
        "updates_per_env_step": s.updates_per_env_step,
        "replay_size": s.replay_size,
        "weights_version": s.weights_version,
        "actors_connected": s.actors_connected,
        "actors": actors,
        "episodes": s.episodes,
        "last_eval_success": if s.has_eval { json!(s.last_eval_success) } else { Value::Null },
        "guidance_fractions": s.guidance_fractions,
        "transitions_per_sec": s.transitions_per_sec,
        "updates_per_sec": s.updates_per_sec,
        "rejected_batches": s.rejected_batches,
        "duplicates_dropped": s.duplicates_dropped,
        "protocol_version": s.protocol_version,
        "session_id": s.session_id,
    })
}

fn eval_text(s: &v1::StatusReply) -> String {
    if s.has_eval {
        format!("{:.2}", s.last_eval_success)
    } else {
        "-".into()
    }
}

/// A human-readable table.
pub fn to_table(s: &v1::StatusReply) -> String {
    let mut out = String::new();
    let rows: Vec<(&str, String)> = vec![
        ("env steps", s.env_steps.to_string()),
        ("updates", s.updates.to_string()),
        (
            "updates / env step",
            format!("{:.3}", s.updates_per_env_step),
        ),
        ("replay size", s.replay_size.to_string()),
        ("weights version", s.weights_version.to_string()),
        ("episodes", s.episodes.to_string()),
        ("last eval success", eval_text(s)),
        ("transitions / s", format!("{:.1}", s.transitions_per_sec)),
        ("updates / s", format!("{:.1}", s.updates_per_sec)),
        (
            "guidance",
            if s.guidance_fractions.is_empty() {
                "-".into()
            } else {
                s.guidance_fractions
                    .iter()
                    .map(|(k, v)| format!("{k} {v:.2}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            },
        ),
        (
            "rejected batches",
            if s.rejected_batches.is_empty() {
                "0".into()
            } else {
                s.rejected_batches
                    .iter()
                    .map(|(k, v)| format!("{k} {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            },
        ),
        ("duplicates dropped", s.duplicates_dropped.to_string()),
        (
            "actors connected",
            format!("{} of {}", s.actors_connected, s.actors.len()),
        ),
        ("session", s.session_id.clone()),
    ];
    for (k, v) in rows {
        out.push_str(&format!("{k:<20} {v}\n"));
    }
    if !s.actors.is_empty() {
        out.push_str(&format!(
            "\n{:<24} {:>9} {:>10} {:>8} {:>6} {:>9} {:>10}\n",
            "actor", "connected", "env steps", "episodes", "lag", "weights", "last seen"
        ));
        for a in &s.actors {
            out.push_str(&format!(
                "{:<24} {:>9} {:>10} {:>8} {:>6} {:>9} {:>8}ms\n",
                a.actor_id,
                if a.connected { "yes" } else { "no" },
                a.env_steps,
                a.episodes,
                a.lag,
                a.weights_version,
                a.last_seen_ms
            ));
        }
    }
    out
}

/// One progress line, for `iob launch`.
pub fn to_line(s: &v1::StatusReply, total: u64) -> String {
    let rejected: u64 = s.rejected_batches.values().sum();
    format!(
        "step {}/{} | updates {} ({:.2}/step) | {:.0} steps/s {:.0} updates/s | replay {} | actors {}/{} | eval {} | weights v{}{}",
        s.env_steps,
        total,
        s.updates,
        s.updates_per_env_step,
        s.transitions_per_sec,
        s.updates_per_sec,
        s.replay_size,
        s.actors_connected,
        s.actors.len(),
        eval_text(s),
        s.weights_version,
        if rejected > 0 {
            format!(" | rejected {rejected}")
        } else {
            String::new()
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_has_the_documented_fields_and_null_before_an_eval() {
        let mut s = v1::StatusReply {
            env_steps: 5,
            updates: 3,
            actors_connected: 2,
            ..Default::default()
        };
        let j = to_json(&s);
        for key in [
            "env_steps",
            "updates",
            "actors_connected",
            "replay_size",
            "weights_version",
            "last_eval_success",
            "duplicates_dropped",
        ] {
            assert!(j.get(key).is_some(), "{key} missing");
        }
        assert!(j["last_eval_success"].is_null());
        s.has_eval = true;
        s.last_eval_success = 0.5;
        assert_eq!(to_json(&s)["last_eval_success"], 0.5);
        assert!(to_table(&s).contains("last eval success    0.50"));
        assert!(to_line(&s, 10).starts_with("step 5/10"));
    }
}
