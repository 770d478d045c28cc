//! `iob continual run` with the real binary on the point task: Fine-tuning, PackNet and
//! PackNet+IOB through a two-task sequence (PackNet's first task evaluates the same after
//! the second, Fine-tuning's does not), a second run skips everything, and a sequence
//! stopped with SIGTERM mid-task resumes to the same evaluations as one never stopped (and
//! refuses to, naming the key, when the suite changed meanwhile), each run keeping its
//! provenance (`provenance.json`); `iob continual status` and `run --dry-run` say where
//! each chain stands, and a chain another run holds is left to it.

use std::fs;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn iob(cwd: &Path) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_iob"));
    command.current_dir(cwd);
    command
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn show(out: &Output) -> String {
    format!(
        "status {}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        text(&out.stdout),
        text(&out.stderr)
    )
}

fn json(path: &Path) -> serde_json::Value {
    let body = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&body).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The commit the binary under test was built from: this repository's HEAD (None
/// outside a checkout).
fn this_repository_head() -> Option<String> {
    Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| text(&o.stdout).trim().to_owned())
}

/// A two-task point-reach sequence, `methods` × seed 1, 600 steps a task.
fn write_suite(dir: &Path, methods: &str, reference: bool) {
    let base = r#"
        [run]
        eval_every = 200
        eval_episodes = 2
        checkpoint_every = 100
        checkpoint_replay = true
        log_every = 100
        threads = 1
        [agent]
        algorithm = "sac"
        actor_hidden = [32, 32]
        critic_hidden = [32, 32]
        critics = 2
        batch_size = 32
        random_steps = 100
        guidance_start = 100
        replay_capacity = 10_000
        "#;
    fs::write(dir.join("base.toml"), base).unwrap();
    let suite = format!(
        r#"
        [suite]
        name = "t"
        base = "base.toml"
        out_dir = "results"
        tasks = ["point-reach", "point-reach"]
        seeds = [1]
        methods = [{methods}]
        steps_per_task = 600
        retrain_steps = 100
        eval_episodes = 4
        reference = {reference}
        curve_episodes = {curve}
        "#,
        curve = u8::from(reference)
    );
    fs::write(dir.join("suite.toml"), suite).unwrap();
}

/// `(after_task, task_index) -> (success, return)` as written in `continual_eval.csv`.
fn rows(path: &Path) -> Vec<((String, String), (String, String))> {
    let body = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    body.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                (f[0].to_owned(), f[3].to_owned()),
                (f[5].to_owned(), f[6].to_owned()),
            )
        })
        .collect()
}

#[test]
fn packnet_remembers_its_first_task_exactly_and_fine_tuning_does_not() {
    let dir = tempfile::tempdir().unwrap();
    write_suite(dir.path(), r#""finetune", "packnet", "packnet-iob""#, true);
    let out = iob(dir.path())
        .args(["continual", "run", "--suite", "suite.toml", "--jobs", "2"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", show(&out));
    assert!(
        text(&out.stdout)
            .contains("3 of 3 chains complete, 1 references done, 7 task runs trained, 0 failed"),
        "{}",
        show(&out)
    );
    for method in ["finetune", "packnet", "packnet-iob"] {
        let chain = dir.path().join("results").join(method).join("seed-1");
        let r = rows(&chain.join("continual_eval.csv"));
        assert_eq!(r.len(), 4, "{method}: {r:?}");
        let first_after = |after: &str| {
            r.iter()
                .find(|((a, t), _)| a == after && t == "0")
                .unwrap()
                .1
                .clone()
        };
        if method == "finetune" {
            assert_ne!(first_after("0"), first_after("1"), "fine-tuning forgets");
        } else {
            assert_eq!(first_after("0"), first_after("1"), "{method} remembers");
        }
        let second = fs::read_to_string(chain.join("01-point-reach/config.toml")).unwrap();
        assert!(second.contains("inherit = "), "{second}");
        assert_eq!(
            second.contains("actor.safetensors"),
            method == "packnet-iob",
            "only PackNet+IOB reuses the first task's policy"
        );
    }
    // Each task run and the reference say which run of the suite they are and which commit
    // the binary was built from (the temporary folder is no checkout: `commit` is null).
    let built = this_repository_head();
    let records = [
        ("finetune/seed-1/00-point-reach", "finetune", Some(0)),
        ("packnet/seed-1/01-point-reach", "packnet", Some(1)),
        ("packnet-iob/seed-1/01-point-reach", "packnet-iob", Some(1)),
        ("reference/point-reach/sac/seed-1", "reference", None),
    ];
    for (run, method, task_index) in records {
        let record = json(&dir.path().join("results").join(run).join("provenance.json"));
        assert_eq!(record["suite"], "t", "{run}: {record}");
        assert_eq!(record["method"], method, "{run}: {record}");
        assert_eq!(record["seed"], 1, "{run}: {record}");
        assert_eq!(record["task"], "point-reach", "{run}: {record}");
        assert_eq!(record["task_index"], serde_json::json!(task_index), "{run}");
        assert!(record["commit"].is_null(), "{run}: {record}");
        assert_eq!(record["build_commit"], serde_json::json!(built), "{run}");
        assert_eq!(record["resumed_at"], serde_json::json!([]), "{run}");
    }
    let again = iob(dir.path())
        .args(["continual", "run", "--suite", "suite.toml"])
        .output()
        .unwrap();
    assert!(again.status.success(), "{}", show(&again));
    assert!(
        text(&again.stdout).contains("3 of 3 chains complete, 1 references done, 0 task runs"),
        "{}",
        show(&again)
    );

    // The report: Table 3's numbers per method, FT against the single-task SAC reference.
    let report = iob(dir.path())
        .args(["report", "results", "--json"])
        .output()
        .unwrap();
    assert!(report.status.success(), "{}", show(&report));
    let json: serde_json::Value = serde_json::from_slice(&report.stdout).unwrap();
    for method in ["finetune", "packnet", "packnet-iob"] {
        let m = &json["methods"][method];
        assert!(m["success"].is_number(), "{method}: {m}");
        assert!(m["forgetting"].is_number(), "{method}: {m}");
        assert_eq!(m["seeds"], serde_json::json!([1]), "{method}: {m}");
        assert!(m.get("ft").is_some(), "{method}: {m}");
    }
    assert_eq!(json["methods"]["packnet"]["forgetting"], 0.0);
    // Every task evaluated at each evaluation (every 200 steps of 600, two tasks): a
    // point every 200 steps of the sequence.
    let curve = json["methods"]["finetune"]["curve"].as_array().unwrap();
    let steps: Vec<u64> = curve
        .iter()
        .map(|p| p["env_step"].as_u64().unwrap())
        .collect();
    assert_eq!(steps, [200, 400, 600, 800, 1000, 1200], "{curve:?}");
    assert!(json["reference_auc"][0].is_number(), "{json}");
    assert!(
        json["methods"]["packnet"]["success_ci"].is_array(),
        "{json}"
    );
    // Each method against PackNet: the differences, their intervals, PackNet itself left out.
    let versus = iob(dir.path())
        .args(["report", "results", "--json", "--versus", "packnet"])
        .output()
        .unwrap();
    assert!(versus.status.success(), "{}", show(&versus));
    let versus: serde_json::Value = serde_json::from_slice(&versus.stdout).unwrap();
    let v = &versus["versus"];
    assert_eq!(v["baseline"], "packnet", "{v}");
    assert!(v["methods"].get("packnet").is_none(), "{v}");
    for method in ["finetune", "packnet-iob"] {
        let success = &v["methods"][method]["success"];
        let expected = json["methods"][method]["success"].as_f64().unwrap()
            - json["methods"]["packnet"]["success"].as_f64().unwrap();
        assert!(
            (success["difference"].as_f64().unwrap() - expected).abs() < 1e-12,
            "{method}: {success}"
        );
        assert!(success["ci"].is_array(), "{method}: {success}");
    }
    let unknown = iob(dir.path())
        .args(["report", "results", "--versus", "cup"])
        .output()
        .unwrap();
    assert!(
        !unknown.status.success() && show(&unknown).contains("no complete chain of `cup`"),
        "{}",
        show(&unknown)
    );
    let written = iob(dir.path())
        .args(["report", "results"])
        .output()
        .unwrap();
    assert!(written.status.success(), "{}", show(&written));
    for name in [
        "report.md",
        "report.json",
        "continual_curve.png",
        "continual_curve.svg",
    ] {
        assert!(
            dir.path().join("results/report").join(name).is_file(),
            "{name}"
        );
    }
}

#[test]
fn a_sequence_stopped_mid_task_resumes_to_the_same_evaluations() {
    let whole = tempfile::tempdir().unwrap();
    write_suite(whole.path(), r#""packnet""#, false);
    let out = iob(whole.path())
        .args(["continual", "run", "--suite", "suite.toml"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", show(&out));

    let dir = tempfile::tempdir().unwrap();
    write_suite(dir.path(), r#""packnet""#, false);
    let second = dir.path().join("results/packnet/seed-1/01-point-reach");
    let running = iob(dir.path())
        .args(["continual", "run", "--suite", "suite.toml"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let began = Instant::now();
    while !second.join("checkpoints/latest.safetensors").is_file() {
        assert!(
            began.elapsed() < Duration::from_secs(120),
            "no checkpoint of the second task after 120 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let killed = Command::new("kill")
        .args(["-TERM", &running.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = running.wait_with_output().unwrap();
    assert!(!out.status.success(), "a stopped sequence exits non-zero");
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(second.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["interrupted"], true, "{}", show(&out));
    let status = iob(dir.path())
        .args(["continual", "status", "--suite", "suite.toml"])
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", show(&status));
    assert!(
        text(&status.stdout).contains("0 of 1 chains complete")
            && text(&status.stdout).contains("task 2 of 2 (point-reach): partial (step "),
        "{}",
        show(&status)
    );

    // The suite changed under the stopped task: refused, naming the key.
    let base = fs::read_to_string(dir.path().join("base.toml")).unwrap();
    fs::write(
        dir.path().join("base.toml"),
        base.replace("batch_size = 32", "batch_size = 16"),
    )
    .unwrap();
    let refused = iob(dir.path())
        .args(["continual", "run", "--suite", "suite.toml"])
        .output()
        .unwrap();
    assert!(!refused.status.success(), "{}", show(&refused));
    assert!(
        text(&refused.stdout).contains("`agent.batch_size`"),
        "{}",
        show(&refused)
    );
    fs::write(dir.path().join("base.toml"), base).unwrap();

    let out = iob(dir.path())
        .args(["continual", "run", "--suite", "suite.toml"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", show(&out));
    assert!(
        text(&out.stdout).contains("resumed results/packnet/seed-1/01-point-reach"),
        "{}",
        show(&out)
    );
    let record = json(&second.join("provenance.json"));
    assert_eq!(
        record["resumed_at"].as_array().map(Vec::len),
        Some(1),
        "the resume is on record: {record}"
    );
    let csv = "results/packnet/seed-1/continual_eval.csv";
    assert_eq!(
        rows(&dir.path().join(csv)),
        rows(&whole.path().join(csv)),
        "resumed and uninterrupted sequences evaluate alike"
    );
}

/// `--method` and `--seed` run only the named chains; a name the suite does not have is
/// refused before anything starts, with the suite's names in the message.
#[test]
fn method_and_seed_filters_run_only_the_named_chains() {
    let dir = tempfile::tempdir().unwrap();
    write_suite(dir.path(), r#""finetune", "packnet""#, false);
    for (flag, value, says) in [
        ("--method", "packnet-iob", "finetune, packnet"),
        ("--seed", "7", "[1]"),
    ] {
        let out = iob(dir.path())
            .args(["continual", "run", "--suite", "suite.toml", flag, value])
            .output()
            .unwrap();
        assert!(!out.status.success(), "{}", show(&out));
        assert!(text(&out.stderr).contains(says), "{}", show(&out));
        assert!(!dir.path().join("results").exists(), "nothing may start");
    }
    let dry = iob(dir.path())
        .args(["continual", "run", "--suite", "suite.toml", "--dry-run"])
        .output()
        .unwrap();
    assert!(dry.status.success(), "{}", show(&dry));
    assert!(
        text(&dry.stdout).contains("every task of 2 chains and 0 references resolves")
            && text(&dry.stdout).matches("pending").count() == 2,
        "{}",
        show(&dry)
    );
    assert!(
        !dir.path().join("results").exists(),
        "a dry run starts nothing"
    );
    let out = iob(dir.path())
        .args([
            "continual",
            "run",
            "--suite",
            "suite.toml",
            "--method",
            "packnet",
            "--seed",
            "1",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", show(&out));
    assert!(
        dir.path()
            .join("results/packnet/seed-1/continual_eval.csv")
            .is_file()
    );
    assert!(!dir.path().join("results/finetune").exists());
    let status = iob(dir.path())
        .args(["continual", "status", "--suite", "suite.toml"])
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", show(&status));
    let table = text(&status.stdout);
    let row = |method: &str| {
        table
            .lines()
            .find(|l| l.starts_with(method))
            .unwrap_or_else(|| panic!("no {method} row: {table}"))
            .to_owned()
    };
    assert!(row("packnet").contains("done (2 of 2 tasks)"), "{table}");
    assert!(row("finetune").contains("pending"), "{table}");
    assert!(table.contains("1 of 2 chains complete"), "{table}");
}

/// A chain that another `iob continual run` holds (its lock file, `seed-1.lock` beside
/// `seed-1/`) is left to that process: nothing of it starts here.
#[test]
fn a_chain_held_by_another_run_is_left_alone() {
    let dir = tempfile::tempdir().unwrap();
    write_suite(dir.path(), r#""finetune", "packnet""#, false);
    fs::create_dir_all(dir.path().join("results/packnet")).unwrap();
    let lock = fs::File::create(dir.path().join("results/packnet/seed-1.lock")).unwrap();
    lock.try_lock().unwrap();
    let out = iob(dir.path())
        .args(["continual", "run", "--suite", "suite.toml"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", show(&out));
    let stdout = text(&out.stdout);
    assert!(
        stdout
            .contains("skipped results/packnet/seed-1: another `iob continual run` is training it")
            && stdout.contains("1 of 2 chains complete")
            && stdout.contains("1 left to another `iob continual run`"),
        "{}",
        show(&out)
    );
    assert!(!dir.path().join("results/packnet/seed-1").exists());
    assert!(
        dir.path()
            .join("results/finetune/seed-1/continual_eval.csv")
            .is_file()
    );
}
