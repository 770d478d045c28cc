//! The distributed runtime through the real `iob` binary, on the point task with tiny
//! networks: `iob launch` over both transports (status while it runs, the run folder
//! after), an actor killed mid-run, and a learner stopped and resumed from its checkpoint
//! while its actor waits. Every wait is bounded; processes are killed on failure.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::{
    BATCH, Guard, assert_resumed_and_finished, config, iob, read_json, spawn, spawn_learner,
    wait_for_file,
};

/// These tests start several processes each and assert on timing-dependent progress; on a
/// 2-core machine side-by-side runs starve each other, so they run one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    // A failed test must not fail the others through the poisoned lock.
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// `iob actor` "a0" feeding the learner at `addr` (it gives up after 60 s without one).
fn spawn_actor(cfg: &Path, addr: &str, log: &Path) -> Guard {
    spawn(
        iob()
            .args(["actor", "--id", "a0", "--give-up-after", "60"])
            .args(["--learner", addr, "--config"])
            .arg(cfg),
        log,
    )
}

/// `iob launch` with 2 actors and `--json`, its output in `<dir>/launch.out`.
fn spawn_launch(dir: &Path, cfg: &Path, run: &Path, status_every: &str) -> Guard {
    spawn(
        iob()
            .args([
                "launch",
                "--actors",
                "2",
                "--status-every",
                status_every,
                "--json",
                "--config",
            ])
            .arg(cfg)
            .arg("--out")
            .arg(run),
        &dir.join("launch.out"),
    )
}

/// `iob status --json`, or `None` while the learner does not answer.
fn status(addr: &str) -> Option<Value> {
    let out = iob()
        .args(["status", "--addr", addr, "--json"])
        .output()
        .unwrap();
    out.status
        .success()
        .then(|| serde_json::from_slice(&out.stdout).expect("status --json prints one JSON object"))
}

fn wait_for_status(addr: &str, limit: Duration, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
    let start = Instant::now();
    loop {
        if let Some(s) = status(addr)
            && ok(&s)
        {
            return s;
        }
        assert!(
            start.elapsed() < limit,
            "status never showed {what} within {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn steps(s: &Value) -> u64 {
    s["env_steps"].as_u64().unwrap()
}

/// Runs `cmd` to the end; it must succeed and print one JSON value on stdout.
fn json_output(cmd: &mut Command) -> Value {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn setup(
    name: &str,
    transport: &str,
    total: u64,
    extra: &str,
) -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("run.toml");
    std::fs::write(&cfg, config(name, transport, total, extra)).unwrap();
    let run = dir.path().join("run");
    (dir, cfg, run)
}

fn launch_runs_to_completion(transport: &str) {
    // Long enough (a few seconds) that the status polls below see env steps grow even when
    // the machine is quiet: at 1000 steps a gRPC run once ended before the second poll.
    let total = 4000;
    let (dir, cfg, run) = setup(&format!("launch-{transport}"), transport, total, "");
    let mut launch = spawn_launch(dir.path(), &cfg, &run, "1");
    let addr = wait_for_file(&run.join("learner.addr"), Duration::from_secs(60));
    let first = wait_for_status(&addr, Duration::from_secs(60), "env steps", |s| {
        steps(s) > 0
    });
    for key in [
        "env_steps",
        "updates",
        "actors_connected",
        "replay_size",
        "weights_version",
        "last_eval_success",
        "updates_per_env_step",
        "actors",
        "episodes",
        "guidance_fractions",
        "transitions_per_sec",
        "updates_per_sec",
        "rejected_batches",
    ] {
        assert!(
            first.get(key).is_some(),
            "status --json lacks {key}: {first}"
        );
    }
    // Follow the run to its end (the learner stops answering): env steps grow, actors
    // show up as connected, weights go out.
    let (mut seen_steps, mut most_connected, mut newest_weights) = (vec![steps(&first)], 0, 0);
    let start = Instant::now();
    while let Some(s) = status(&addr) {
        if steps(&s) != *seen_steps.last().unwrap() {
            seen_steps.push(steps(&s));
        }
        most_connected = most_connected.max(s["actors_connected"].as_u64().unwrap());
        newest_weights = newest_weights.max(s["weights_version"].as_u64().unwrap());
        assert!(
            start.elapsed() < Duration::from_secs(150),
            "the run did not end"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        seen_steps.len() >= 2 && seen_steps.windows(2).all(|w| w[0] < w[1]),
        "env steps {seen_steps:?}"
    );
    assert!(most_connected >= 1, "no actor ever showed as connected");
    assert!(
        newest_weights >= 2,
        "weights version stayed at {newest_weights}"
    );
    let status = launch.wait(Duration::from_secs(150));
    let out = std::fs::read_to_string(dir.path().join("launch.out")).unwrap();
    assert!(status.success(), "iob launch failed:\n{out}");
    assert!(
        out.contains(&format!("/{total} | updates")),
        "no progress lines in:\n{out}"
    );

    let summary = read_json(&run.join("summary.json"));
    assert!(summary["env_steps"].as_u64().unwrap() >= total, "{summary}");
    assert_eq!(summary["interrupted"], false);
    assert_eq!(summary["transport"], transport);
    assert_eq!(summary["actors_registered"], 2, "{summary}");
    assert!(summary["final_success_rate"].is_number(), "{summary}");
    // Ratio 1 within a batch or two of rounding: the learner does the owed updates at the end.
    let ratio = summary["updates_per_env_step"].as_f64().unwrap();
    assert!((ratio - 1.0).abs() < 0.01, "updates per env step {ratio}");
    for file in [
        "updates.csv",
        "eval.csv",
        "episodes.csv",
        "actor.safetensors",
        "checkpoints/latest.safetensors",
    ] {
        assert!(run.join(file).is_file(), "{file} missing");
    }
    let counters = read_json(&run.join("checkpoints/learner.json"));
    assert_eq!(counters["env_steps"], summary["env_steps"]);
    assert_eq!(counters["updates"], summary["updates"]);
    for log in ["learner", "actor-0", "actor-1"] {
        let text = std::fs::read_to_string(run.join(format!("logs/{log}.log"))).unwrap();
        assert!(!text.contains("ERROR"), "{log}.log has errors:\n{text}");
    }
}

#[test]
fn launch_over_iceoryx2_runs_to_completion_and_answers_status() {
    let _serial = serial();
    launch_runs_to_completion("iceoryx2");
}

#[test]
fn launch_over_grpc_runs_to_completion_and_answers_status() {
    let _serial = serial();
    launch_runs_to_completion("grpc");
}

#[test]
fn a_killed_actor_is_restarted_and_replay_only_holds_whole_batches() {
    let _serial = serial();
    let total = 1400;
    let (dir, cfg, run) = setup("kill", "iceoryx2", total, "");
    let mut launch = spawn_launch(dir.path(), &cfg, &run, "0");
    let addr = wait_for_file(&run.join("learner.addr"), Duration::from_secs(60));
    let before = wait_for_status(&addr, Duration::from_secs(60), "400 env steps", |s| {
        steps(s) >= 400
    });
    let processes = read_json(&run.join("processes.json"));
    let victim = processes["actors"]["actor-0"].as_u64().unwrap().to_string();
    assert!(
        Command::new("kill")
            .args(["-9", &victim])
            .status()
            .unwrap()
            .success()
    );

    // The learner goes on, and the launcher brings actor-0 back.
    let mut sizes = Vec::new();
    let start = Instant::now();
    loop {
        if let Some(s) = status(&addr) {
            sizes.push((s["replay_size"].as_u64().unwrap(), steps(&s)));
        }
        let restarted = read_json(&run.join("processes.json"))["actors"]["actor-0"].as_u64();
        if restarted.is_some_and(|pid| pid.to_string() != victim) {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "actor-0 was not restarted"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let status = launch.wait(Duration::from_secs(150));
    let out = std::fs::read_to_string(dir.path().join("launch.out")).unwrap();
    assert!(status.success(), "iob launch failed:\n{out}");
    let report: Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert!(report["actor_restarts"].as_u64().unwrap() >= 1, "{report}");
    let summary = &report["summary"];
    assert!(summary["env_steps"].as_u64().unwrap() >= total);
    assert!(summary["env_steps"].as_u64().unwrap() > steps(&before));
    assert!(
        summary["rejected_batches"].as_object().unwrap().is_empty(),
        "{summary}"
    );
    // Every batch holds BATCH transitions: a replay that ever held a partial one would
    // show a size (or step count) off the multiple.
    sizes.push((
        summary["env_steps"].as_u64().unwrap(),
        summary["env_steps"].as_u64().unwrap(),
    ));
    for (size, steps) in &sizes {
        assert_eq!(
            size % BATCH,
            0,
            "replay size {size} is not a whole number of batches"
        );
        assert_eq!(
            steps % BATCH,
            0,
            "env steps {steps} are not a whole number of batches"
        );
    }
    // The restarted actor ran: its log has two registrations.
    let log = std::fs::read_to_string(run.join("logs/actor-0.log")).unwrap();
    assert!(log.matches("registered").count() >= 2, "{log}");
}

#[test]
fn a_stopped_learner_resumes_from_its_checkpoint_and_the_actor_reconnects_grpc() {
    let _serial = serial();
    resume_with("grpc");
}

#[test]
fn a_stopped_learner_resumes_from_its_checkpoint_and_the_actor_reconnects_iceoryx2() {
    let _serial = serial();
    resume_with("iceoryx2");
}

fn resume_with(transport: &str) {
    let total = 1600;
    let (dir, cfg, run) = setup(&format!("resume-{transport}"), transport, total, "");
    let (mut learner, addr) = spawn_learner(&cfg, &run, &dir.path().join("learner1.log"));
    let mut actor = spawn_actor(&cfg, &addr, &dir.path().join("actor.log"));
    let first = wait_for_status(&addr, Duration::from_secs(60), "500 env steps", |s| {
        steps(s) >= 500
    });

    // SIGTERM: the learner stops with a final checkpoint of its counters.
    learner.signal("-TERM");
    assert!(learner.wait(Duration::from_secs(60)).success());
    let saved = read_json(&run.join("checkpoints/learner.json"));
    let saved_steps = saved["env_steps"].as_u64().unwrap();
    let saved_updates = saved["updates"].as_u64().unwrap();
    assert!(
        saved_steps >= steps(&first) && saved_steps < total,
        "{saved}"
    );
    assert_eq!(read_json(&run.join("summary.json"))["interrupted"], true);
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        actor.child().try_wait().unwrap().is_none(),
        "the actor must wait for the learner to come back"
    );

    // Same address: the actor reconnects with backoff and the counters go on from the checkpoint.
    let mut learner = spawn(
        iob()
            .args(["learner", "--listen", &addr, "--resume"])
            .arg(&run),
        &dir.path().join("learner2.log"),
    );
    let resumed = wait_for_status(&addr, Duration::from_secs(60), "the resumed learner", |s| {
        s["session_id"] != first["session_id"]
    });
    assert!(steps(&resumed) >= saved_steps, "{resumed}");
    assert!(
        resumed["updates"].as_u64().unwrap() >= saved_updates,
        "{resumed}"
    );
    wait_for_status(
        &addr,
        Duration::from_secs(60),
        "the actor feeding the resumed learner",
        |s| steps(s) > saved_steps && s["actors_connected"].as_u64() == Some(1),
    );
    let log2 = dir.path().join("learner2.log");
    assert!(
        learner.wait(Duration::from_secs(150)).success(),
        "{}",
        std::fs::read_to_string(&log2).unwrap()
    );
    let actor_status = actor.wait(Duration::from_secs(30));
    assert!(
        actor_status.success(),
        "{}",
        std::fs::read_to_string(dir.path().join("actor.log")).unwrap()
    );
    let summary = read_json(&run.join("summary.json"));
    assert_resumed_and_finished(&summary, saved_steps, total);
    // One TensorBoard event file per learner process, and the CSVs in env_step order.
    let event_files = std::fs::read_dir(run.join("tensorboard")).unwrap().count();
    assert_eq!(event_files, 2, "event files of the two learner processes");
    for name in ["eval.csv", "updates.csv", "episodes.csv"] {
        let text = std::fs::read_to_string(run.join(name)).unwrap();
        let column: Vec<u64> = text
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap().parse().unwrap())
            .collect();
        assert!(
            !column.is_empty() && column.is_sorted(),
            "{name}: {column:?}"
        );
    }
    // The actor re-registered before sending to the new learner: nothing was turned away.
    assert!(
        summary["rejected_batches"].as_object().unwrap().is_empty(),
        "{summary}"
    );
    let report: Value = serde_json::from_str(
        std::fs::read_to_string(dir.path().join("actor.log"))
            .unwrap()
            .lines()
            .last()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(report["exit"], "run over", "{report}");
}

#[test]
fn a_killed_learner_is_restarted_by_launch_from_its_checkpoint() {
    let _serial = serial();
    let total = 1600;
    let (dir, cfg, run) = setup("kill-learner", "grpc", total, "");
    let mut launch = spawn_launch(dir.path(), &cfg, &run, "0");
    let addr = wait_for_file(&run.join("learner.addr"), Duration::from_secs(60));
    // Past the first checkpoint (checkpoint_every = 400).
    let counters = run.join("checkpoints/learner.json");
    let before = wait_for_status(&addr, Duration::from_secs(60), "a checkpoint", |s| {
        steps(s) >= 500 && counters.is_file()
    });
    let victim = read_json(&run.join("processes.json"))["learner"]
        .as_u64()
        .unwrap()
        .to_string();
    assert!(
        Command::new("kill")
            .args(["-9", &victim])
            .status()
            .unwrap()
            .success()
    );
    // The dead learner writes no more checkpoints: this is where the restart begins.
    let saved = read_json(&counters)["env_steps"].as_u64().unwrap();
    assert!(saved >= 400, "checkpoint at {saved}");

    // The launcher restarts it (same address) and the counters go on from the checkpoint.
    let resumed = wait_for_status(
        &addr,
        Duration::from_secs(60),
        "the restarted learner",
        |s| s["session_id"] != before["session_id"],
    );
    assert!(steps(&resumed) >= saved, "{resumed}");
    let pid = read_json(&run.join("processes.json"))["learner"].as_u64();
    assert!(
        pid.is_some_and(|p| p.to_string() != victim),
        "processes.json names the restarted learner: {pid:?}"
    );
    let status = launch.wait(Duration::from_secs(150));
    let out = std::fs::read_to_string(dir.path().join("launch.out")).unwrap();
    assert!(status.success(), "iob launch failed:\n{out}");
    let report: Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(report["learner_restarts"], 1, "{report}");
    assert_eq!(report["actor_restarts"], 0, "{report}");
    let summary = read_json(&run.join("summary.json"));
    assert_eq!(summary["learner_restarts"], 1, "{summary}");
    assert_resumed_and_finished(&summary, saved, total);
    assert!(
        summary["rejected_batches"].as_object().unwrap().is_empty(),
        "{summary}"
    );
    let log = std::fs::read_to_string(run.join("logs/learner.log")).unwrap();
    assert!(log.contains("resuming from checkpoint"), "{log}");
}

/// SAC on the point task, one environment: `iob train` and `iob launch` with one actor at
/// one update per env step. Measured (2 loaded cores): both first succeed at step 3000 and
/// reach best success 0.9 (train) and 0.7 (distributed) within 5000 steps, in ~15 s each.
const EQUIVALENCE: &str = r#"
[run]
name = "equivalence"
total_env_steps = 6000
eval_every = 500
eval_episodes = 10
checkpoint_every = 0
log_every = 500
threads = 1
[env]
task = "point-reach"
envs_per_actor = 1
[agent]
algorithm = "sac"
actor_hidden = [64, 64]
critic_hidden = [64, 64]
critics = 2
batch_size = 128
random_steps = 500
guidance_start = 0
replay_capacity = 100000
updates_per_step = 1.0
[distributed]
transport = "iceoryx2"
listen = "127.0.0.1:0"
batch_transitions = 10
weights_every = 10
rate_tolerance = 20
"#;

#[test]
fn one_actor_at_ratio_one_learns_the_point_task_like_iob_train() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("eq.toml");
    std::fs::write(&cfg, EQUIVALENCE).unwrap();
    let train = json_output(
        iob()
            .args(["train", "--no-progress", "--json", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(dir.path().join("train")),
    );
    let report = json_output(
        iob()
            .args([
                "launch",
                "--actors",
                "1",
                "--status-every",
                "0",
                "--json",
                "--config",
            ])
            .arg(&cfg)
            .arg("--out")
            .arg(dir.path().join("dist")),
    );
    let dist = &report["summary"];
    let ratio = dist["updates_per_env_step"].as_f64().unwrap();
    assert!((ratio - 1.0).abs() < 0.01, "{dist}");
    // Tolerance: the distributed run succeeds, no more than 2000 steps after the trainer
    // first did, and reaches a best success rate of at least 0.3 as the trainer must too.
    let first = |s: &Value| s["first_success_step"].as_u64();
    let train_first =
        first(&train).unwrap_or_else(|| panic!("iob train did not learn the point task: {train}"));
    let dist_first =
        first(dist).unwrap_or_else(|| panic!("the distributed run never succeeded: {dist}"));
    assert!(
        dist_first <= train_first + 2000,
        "distributed first success at {dist_first}, train at {train_first}"
    );
    for (who, s) in [("train", &train), ("distributed", dist)] {
        let best = s["best_success_rate"].as_f64().unwrap();
        assert!(best >= 0.3, "{who}: best success rate {best}: {s}");
    }
}

/// Two network namespaces joined by a veth pair; removed on drop.
struct NetnsPair {
    learner_ns: String,
    actor_ns: String,
    learner_ip: String,
}

impl NetnsPair {
    fn ip(args: &[&str]) -> Result<(), String> {
        let out = Command::new("ip")
            .args(args)
            .output()
            .map_err(|e| format!("ip: {e}"))?;
        if out.status.success() {
            Ok(())
        } else {
            Err(format!(
                "ip {}: {}",
                args.join(" "),
                String::from_utf8_lossy(&out.stderr).trim()
            ))
        }
    }

    fn create() -> Result<Self, String> {
        let id = std::process::id();
        let pair = Self {
            learner_ns: format!("iob-l-{id}"),
            actor_ns: format!("iob-a-{id}"),
            learner_ip: format!("10.231.{}.1", id % 250),
        };
        let actor_ip = format!("10.231.{}.2/24", id % 250);
        let (va, vb) = (format!("iobv{id}a"), format!("iobv{id}b"));
        let (l, a) = (pair.learner_ns.as_str(), pair.actor_ns.as_str());
        let learner_cidr = format!("{}/24", pair.learner_ip);
        Self::ip(&["netns", "add", l])?;
        Self::ip(&["netns", "add", a])?;
        Self::ip(&["link", "add", &va, "type", "veth", "peer", "name", &vb])?;
        Self::ip(&["link", "set", &va, "netns", l])?;
        Self::ip(&["link", "set", &vb, "netns", a])?;
        for (ns, dev, addr) in [(l, &va, &learner_cidr), (a, &vb, &actor_ip)] {
            Self::ip(&["-n", ns, "addr", "add", addr, "dev", dev])?;
            Self::ip(&["-n", ns, "link", "set", dev, "up"])?;
            Self::ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(pair)
    }

    /// `iob learner` in the learner's namespace on its address (any free port), and the
    /// address it serves on.
    fn spawn_learner(&self, cfg: &Path, run: &Path, log: &Path) -> (Guard, String) {
        let listen = format!("{}:0", self.learner_ip);
        let learner = spawn(
            self.exec(&self.learner_ns)
                .args(["learner", "--listen", &listen, "--config"])
                .arg(cfg)
                .arg("--out")
                .arg(run),
            log,
        );
        let addr = wait_for_file(&run.join("learner.addr"), Duration::from_secs(60));
        assert!(addr.starts_with(&self.learner_ip), "{addr}");
        (learner, addr)
    }

    fn exec(&self, ns: &str) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns, env!("CARGO_BIN_EXE_iob")]);
        c
    }
}

impl Drop for NetnsPair {
    fn drop(&mut self) {
        // Deleting a namespace removes its end of the veth pair, and so the pair.
        let _ = Self::ip(&["netns", "del", &self.learner_ns]);
        let _ = Self::ip(&["netns", "del", &self.actor_ns]);
    }
}

#[test]
fn learner_and_actor_in_two_network_namespaces_over_grpc() {
    let _serial = serial();
    let pair = NetnsPair::create().unwrap_or_else(|why| {
        panic!("cannot create network namespaces here ({why}); run as root with iproute2")
    });
    let (dir, cfg, run) = setup("netns", "grpc", 800, "");
    let (mut learner, addr) = pair.spawn_learner(&cfg, &run, &dir.path().join("learner.log"));
    let mut actor = spawn(
        pair.exec(&pair.actor_ns)
            .args([
                "actor",
                "--id",
                "remote",
                "--give-up-after",
                "60",
                "--learner",
                &addr,
                "--config",
            ])
            .arg(&cfg),
        &dir.path().join("actor.log"),
    );
    // Status across the namespaces, from the actor's side.
    let start = Instant::now();
    loop {
        let out = pair
            .exec(&pair.actor_ns)
            .args(["status", "--json", "--addr", &addr])
            .output()
            .unwrap();
        if out.status.success() {
            let s: Value = serde_json::from_slice(&out.stdout).unwrap();
            if steps(&s) > 0 {
                break;
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no progress seen from the actor's namespace"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let log = dir.path().join("learner.log");
    assert!(
        learner.wait(Duration::from_secs(120)).success(),
        "{}",
        std::fs::read_to_string(&log).unwrap()
    );
    assert!(actor.wait(Duration::from_secs(30)).success());
    let summary = read_json(&run.join("summary.json"));
    assert!(summary["env_steps"].as_u64().unwrap() >= 800, "{summary}");
    assert_eq!(summary["actors_registered"], 1);
}

#[test]
fn sigterm_stops_a_launch_cleanly_with_a_final_checkpoint() {
    let _serial = serial();
    let (dir, cfg, run) = setup("stop", "iceoryx2", 50_000, "");
    let mut launch = spawn_launch(dir.path(), &cfg, &run, "0");
    let addr = wait_for_file(&run.join("learner.addr"), Duration::from_secs(60));
    wait_for_status(&addr, Duration::from_secs(60), "300 env steps", |s| {
        steps(s) >= 300
    });
    let processes = read_json(&run.join("processes.json"));
    launch.signal("-TERM");
    let status = launch.wait(Duration::from_secs(60));
    let out = std::fs::read_to_string(dir.path().join("launch.out")).unwrap();
    assert!(status.success(), "{out}");
    let report: Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(report["interrupted"], true, "{report}");
    let summary = read_json(&run.join("summary.json"));
    assert_eq!(summary["interrupted"], true);
    let counters = read_json(&run.join("checkpoints/learner.json"));
    assert_eq!(
        counters["env_steps"], summary["env_steps"],
        "the final checkpoint is the stopping point"
    );
    assert!(run.join("checkpoints/latest.safetensors").is_file());
    // Nothing is left running.
    let mut pids = vec![processes["learner"].as_u64().unwrap()];
    pids.extend(
        processes["actors"]
            .as_object()
            .unwrap()
            .values()
            .map(|p| p.as_u64().unwrap()),
    );
    for pid in pids {
        let alive = Command::new("kill")
            .args(["-0", &pid.to_string()])
            .stderr(Stdio::null())
            .status()
            .unwrap()
            .success();
        assert!(!alive, "process {pid} outlived the launcher");
    }
}

/// The processes that use sockets keep SIGPIPE ignored: tokio writes to a socket whose peer
/// has gone with a plain write(2), and at the signal's default such a process is killed
/// instead of seeing the error (a learner was, at the end of a run, as an actor went away).
#[test]
fn the_learner_and_the_actor_ignore_sigpipe() {
    let _serial = serial();
    let (dir, cfg, run) = setup("sigpipe", "grpc", 1_000_000, "");
    let (mut learner, addr) = spawn_learner(&cfg, &run, &dir.path().join("learner.log"));
    let mut actor = spawn_actor(&cfg, &addr, &dir.path().join("actor.log"));
    // Both are past their start once the actor has registered with the learner.
    wait_for_status(&addr, Duration::from_secs(60), "a connected actor", |s| {
        s["actors_connected"].as_u64() >= Some(1)
    });
    for (role, process) in [("learner", &mut learner), ("actor", &mut actor)] {
        let status =
            std::fs::read_to_string(format!("/proc/{}/status", process.child().id())).unwrap();
        let ignored = status
            .lines()
            .find_map(|l| l.strip_prefix("SigIgn:"))
            .map(|mask| u64::from_str_radix(mask.trim(), 16).unwrap())
            .unwrap();
        const SIGPIPE: u32 = 13; // on Linux
        assert!(
            ignored & (1 << (SIGPIPE - 1)) != 0,
            "the {role} does not ignore SIGPIPE (SigIgn {ignored:#x})"
        );
    }
}

/// A self-signed certificate for `ip` (SAN), as PEM files in `dir`: (cert, key).
fn self_signed(dir: &Path, name: &str, ip: &str) -> (PathBuf, PathBuf) {
    let mut params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    params
        .subject_alt_names
        .push(rcgen::SanType::IpAddress(ip.parse().unwrap()));
    let key = rcgen::KeyPair::generate().unwrap();
    let cert = params.self_signed(&key).unwrap();
    let (cert_path, key_path) = (
        dir.join(format!("{name}.crt")),
        dir.join(format!("{name}.key")),
    );
    std::fs::write(&cert_path, cert.pem()).unwrap();
    std::fs::write(&key_path, key.serialize_pem()).unwrap();
    (cert_path, key_path)
}

#[test]
fn across_namespaces_with_tls_a_wrong_token_and_a_client_without_the_ca_are_refused() {
    let _serial = serial();
    let pair = NetnsPair::create().unwrap_or_else(|why| {
        panic!("cannot create network namespaces here ({why}); run as root with iproute2")
    });
    let dir = tempfile::tempdir().unwrap();
    let (cert, key) = self_signed(dir.path(), "learner", &pair.learner_ip);
    let (other_ca, _) = self_signed(dir.path(), "other", &pair.learner_ip);
    let total = 800;
    let base = |extra: &str| config("netns-tls", "grpc", total, extra);
    let learner_cfg = dir.path().join("learner.toml");
    std::fs::write(
        &learner_cfg,
        base(&format!(
            "token = \"right\"\ntls_cert = \"{}\"\ntls_key = \"{}\"",
            cert.display(),
            key.display()
        )),
    )
    .unwrap();
    let actor_cfg = |name: &str, extra: &str| {
        let path = dir.path().join(format!("{name}.toml"));
        std::fs::write(&path, base(extra)).unwrap();
        path
    };
    let with_ca = actor_cfg("with-ca", &format!("tls_ca = \"{}\"", cert.display()));
    let run = dir.path().join("run");
    let (mut learner, addr) =
        pair.spawn_learner(&learner_cfg, &run, &dir.path().join("learner.log"));

    // Each refused client, from the other namespace: (what, config, token).
    let refused = [
        ("the right CA, a wrong token", with_ca.clone(), "wrong"),
        (
            "another CA",
            actor_cfg("other-ca", &format!("tls_ca = \"{}\"", other_ca.display())),
            "right",
        ),
        ("no TLS at all", actor_cfg("plain", ""), "right"),
    ];
    for (what, cfg, token) in &refused {
        let out = pair
            .exec(&pair.actor_ns)
            .env("IOB_TOKEN", token)
            .args([
                "actor",
                "--give-up-after",
                "8",
                "--learner",
                &addr,
                "--config",
            ])
            .arg(cfg)
            .output()
            .unwrap();
        assert!(
            !out.status.success(),
            "{what}: the actor must be refused: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    // The right CA and token: the run goes to its end, and nothing else was registered.
    let mut actor = spawn(
        pair.exec(&pair.actor_ns)
            .env("IOB_TOKEN", "right")
            .args([
                "actor",
                "--give-up-after",
                "60",
                "--learner",
                &addr,
                "--config",
            ])
            .arg(&with_ca),
        &dir.path().join("actor.log"),
    );
    let log = dir.path().join("learner.log");
    assert!(
        learner.wait(Duration::from_secs(150)).success(),
        "{}",
        std::fs::read_to_string(&log).unwrap()
    );
    assert!(actor.wait(Duration::from_secs(30)).success());
    let summary = read_json(&run.join("summary.json"));
    assert!(summary["env_steps"].as_u64().unwrap() >= total, "{summary}");
    assert_eq!(summary["actors_registered"], 1, "{summary}");
}

/// HAAR through `iob launch` (2 actors, 2 environments each): the actors hold their
/// environments' options and ship each block whole when it closes, with its semi-MDP
/// transition in the batches' extra values; the learner trains the high level on them,
/// broadcasts it, evaluates it and checkpoints it.
fn haar_launch_runs_to_completion(transport: &str) {
    let total = 2000;
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("run.toml");
    let text = config(
        &format!("haar-{transport}"),
        transport,
        total,
        "[[sources]]\nkind = \"random\"\n",
    )
    .replace(
        "algorithm = \"iob\"",
        "algorithm = \"haar\"\nhaar_interval = 5",
    );
    assert!(text.contains("\"haar\""));
    std::fs::write(&cfg, text).unwrap();
    let run = dir.path().join("run");
    let mut launch = spawn_launch(dir.path(), &cfg, &run, "0");
    let status = launch.wait(Duration::from_secs(150));
    let out = std::fs::read_to_string(dir.path().join("launch.out")).unwrap();
    assert!(status.success(), "iob launch failed:\n{out}");
    let summary = read_json(&run.join("summary.json"));
    assert_eq!(summary["algorithm"], "haar", "{summary}");
    assert!(summary["env_steps"].as_u64().unwrap() >= total, "{summary}");
    assert!(summary["updates"].as_u64().unwrap() > 1000, "{summary}");
    assert!(summary["final_success_rate"].is_number(), "{summary}");
    assert!(
        summary["rejected_batches"].as_object().unwrap().is_empty(),
        "{summary}"
    );
    // The learner logs the high level's option probabilities (one source: all on it).
    let updates = std::fs::read_to_string(run.join("updates.csv")).unwrap();
    let header = updates.lines().next().unwrap();
    assert!(header.ends_with(",option_random,high_alpha"), "{header}");
    let counters = read_json(&run.join("checkpoints/learner.json"));
    assert_eq!(counters["env_steps"], summary["env_steps"]);
    for log in ["learner", "actor-0", "actor-1"] {
        let text = std::fs::read_to_string(run.join(format!("logs/{log}.log"))).unwrap();
        assert!(!text.contains("ERROR"), "{log}.log has errors:\n{text}");
    }
}

#[test]
fn haar_launch_over_iceoryx2_runs_to_completion() {
    let _serial = serial();
    haar_launch_runs_to_completion("iceoryx2");
}

#[test]
fn haar_launch_over_grpc_runs_to_completion() {
    let _serial = serial();
    haar_launch_runs_to_completion("grpc");
}

/// MAMBA under `iob launch`: the actors run the roll-in/roll-out episodes, their value
/// samples reach the learner with the transitions (none rejected), the learner fits the
/// V^k on them and bootstraps from f^max, and its checkpoint holds them.
fn a_mamba_launch_learns_the_sources_values_from_the_actors_rollouts(transport: &str) {
    let total = 2000;
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("run.toml");
    let text = config(&format!("mamba-{transport}"), transport, total, "")
        .replace("algorithm = \"iob\"", "algorithm = \"mamba\"");
    std::fs::write(&cfg, text).unwrap();
    let run = dir.path().join("run");
    let mut launch = spawn_launch(dir.path(), &cfg, &run, "1");
    let status = launch.wait(Duration::from_secs(180));
    let out = std::fs::read_to_string(dir.path().join("launch.out")).unwrap();
    assert!(status.success(), "iob launch failed:\n{out}");
    let summary = read_json(&run.join("summary.json"));
    assert_eq!(summary["algorithm"], "mamba", "{summary}");
    assert!(summary["env_steps"].as_u64().unwrap() >= total, "{summary}");
    assert!(
        summary["rejected_batches"].as_object().unwrap().is_empty(),
        "{summary}"
    );
    let updates = std::fs::read_to_string(run.join("updates.csv")).unwrap();
    let mut lines = updates.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|c| *c == name)
            .unwrap_or_else(|| panic!("no {name} column in {header:?}"))
    };
    let (loss, f_max) = (col("value_loss"), col("f_max_mean"));
    // The last row that logged a value update: a row whose window saw no update (the
    // learner waiting for data on a loaded machine) logs zeros.
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let last = rows
        .iter()
        .rev()
        .find(|r| r[loss] != 0.0)
        .unwrap_or_else(|| panic!("V^k were never fitted:\n{updates}"));
    assert!(last[loss] > 0.0, "V^k were never fitted:\n{updates}");
    assert!(
        last[f_max] < 0.0,
        "no f^max (the point task's values are negative):\n{updates}"
    );
    let checkpoint = std::fs::read(run.join("checkpoints/latest.safetensors")).unwrap();
    let has = |needle: &[u8]| checkpoint.windows(needle.len()).any(|w| w == needle);
    assert!(has(b"mamba.value.0.0.weight") && has(b"adam.mamba.0.m.0"));
    for log in ["learner", "actor-0", "actor-1"] {
        let text = std::fs::read_to_string(run.join(format!("logs/{log}.log"))).unwrap();
        assert!(!text.contains("ERROR"), "{log}.log has errors:\n{text}");
        assert!(
            !text.contains("dropped value samples"),
            "{log}.log:\n{text}"
        );
    }
}

#[test]
fn a_mamba_launch_over_iceoryx2_learns_the_sources_values_from_the_actors_rollouts() {
    let _serial = serial();
    a_mamba_launch_learns_the_sources_values_from_the_actors_rollouts("iceoryx2");
}

#[test]
fn a_mamba_launch_over_grpc_learns_the_sources_values_from_the_actors_rollouts() {
    let _serial = serial();
    a_mamba_launch_learns_the_sources_values_from_the_actors_rollouts("grpc");
}
