//! `iob report` on a synthetic folder of runs in the real run-folder format: 2 tasks ×
//! {sac, iob} × 3 seeds, one resumed run with repeated rows and one unfinished run.

use std::fs;
use std::path::Path;
use std::process::Command;

fn iob() -> Command {
    Command::new(env!("CARGO_BIN_EXE_iob"))
}

const BUDGET: u64 = 300;

/// Writes a run folder as `iob train` (and `iob experiment run`) would: the success rates
/// are the evaluations at env steps 100, 200, 300 (fewer: an unfinished run).
fn write_run(root: &Path, task: &str, method: &str, seed: u64, success: &[f64]) {
    let dir = root.join(task).join(method).join(format!("seed-{seed}"));
    fs::create_dir_all(dir.join("checkpoints")).unwrap();
    fs::write(
        dir.join("config.toml"),
        format!(
            "[run]\nname = \"t\"\nseed = {seed}\ntotal_env_steps = {BUDGET}\neval_every = 100\n\
             eval_episodes = 10\n\n[env]\ntask = \"{task}\"\nenvs_per_actor = 1\n\n\
             [agent]\nalgorithm = \"{method}\"\ncritics = 4\n"
        ),
    )
    .unwrap();
    let mut eval = "env_step,success_rate,mean_return\n".to_owned();
    let mut updates = "env_step,updates,alpha,entropy".to_owned();
    let guided = method == "iob";
    if guided {
        updates.push_str(",guidance_reach-v3,guidance_push-v3,guidance_target");
    }
    updates.push('\n');
    for (i, s) in success.iter().enumerate() {
        let t = 100 * (i as u64 + 1);
        eval.push_str(&format!("{t},{s},{}\n", s * 100.0));
        updates.push_str(&format!("{t},{t},0.2,-3.5"));
        if guided {
            let target = i as f64 * 0.25;
            updates.push_str(&format!(
                ",{},{},{target}",
                (1.0 - target) / 2.0,
                (1.0 - target) / 2.0
            ));
        }
        updates.push('\n');
    }
    fs::write(dir.join("eval.csv"), eval).unwrap();
    fs::write(dir.join("updates.csv"), updates).unwrap();
    if success.len() as u64 * 100 >= BUDGET {
        fs::write(
            dir.join("summary.json"),
            format!(r#"{{"task": "{task}", "env_steps": {BUDGET}, "interrupted": false}}"#),
        )
        .unwrap();
    }
    if guided {
        fs::write(
            dir.join("experiment.json"),
            format!(r#"{{"suite": "mini", "method": "iob", "target": "{task}", "seed": {seed}, "commit": "abc"}}"#),
        )
        .unwrap();
    }
}

/// AUCs: push-v3 sac 0.2/0.3/0.4 (mean 0.3), iob 0.6/0.65/0.7 (0.65): FT = 0.35/0.7 = 0.5.
/// reach-v3 sac 0.5 ×3, iob 0.75 ×3: FT = 0.5 with no spread. Average FT 0.5.
fn write_runs(root: &Path) {
    for (seed, (sac, iob)) in [
        ([0.0, 0.2, 0.4], [0.4, 0.6, 0.8]),
        ([0.1, 0.3, 0.5], [0.45, 0.65, 0.85]),
        ([0.2, 0.4, 0.6], [0.5, 0.7, 0.9]),
    ]
    .into_iter()
    .enumerate()
    {
        let seed = seed as u64 + 1;
        write_run(root, "push-v3", "sac", seed, &sac);
        write_run(root, "push-v3", "iob", seed, &iob);
        write_run(root, "reach-v3", "sac", seed, &[0.5, 0.5, 0.5]);
        write_run(root, "reach-v3", "iob", seed, &[0.5, 0.75, 1.0]);
    }
    // Resumed from a checkpoint at step 100: step 200 was evaluated twice; the last counts.
    let eval = root.join("push-v3/sac/seed-1/eval.csv");
    fs::write(
        &eval,
        "env_step,success_rate,mean_return\n100,0,0\n200,0.9,90\n200,0.2,20\n300,0.4,40\n",
    )
    .unwrap();
    // Unfinished: were it counted, iob's push-v3 AUC would change.
    write_run(root, "push-v3", "iob", 4, &[0.0]);
}

/// `iob report ARGS --json`, which must succeed, as JSON.
fn report_json(args: &[&std::ffi::OsStr]) -> serde_json::Value {
    let out = iob()
        .arg("report")
        .args(args)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn close(a: &serde_json::Value, b: f64) -> bool {
    a.as_f64().is_some_and(|a| (a - b).abs() < 1e-9)
}

#[test]
fn report_json_has_forward_transfer_with_intervals() {
    let dir = tempfile::tempdir().unwrap();
    write_runs(dir.path());
    let out = iob()
        .arg("report")
        .arg(dir.path())
        .arg("--json")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let tasks = &json["tasks"];

    let push = &tasks["push-v3"];
    assert!(close(&push["sac"]["auc"], 0.3), "{push}");
    assert_eq!(push["sac"]["seeds"], 3);
    assert!(push["sac"]["ft"].is_null() && push["sac"]["ft_ci"].is_null());
    assert!(close(&push["iob"]["auc"], 0.65), "{push}");
    assert_eq!(push["iob"]["seeds"], 3);
    assert!(close(&push["iob"]["ft"], 0.5), "{push}");
    let lo = push["iob"]["ft_ci"][0].as_f64().unwrap();
    let hi = push["iob"]["ft_ci"][1].as_f64().unwrap();
    // Within the FTs of the most extreme resamples: (0.6-0.4)/0.6 and (0.7-0.2)/0.8.
    assert!(
        (1.0 / 3.0 - 1e-9..0.5).contains(&lo) && (0.5..=0.625 + 1e-9).contains(&hi) && hi > 0.5,
        "{lo} {hi}"
    );

    let reach = &tasks["reach-v3"];
    assert!(close(&reach["iob"]["ft"], 0.5), "{reach}");
    assert!(close(&reach["iob"]["ft_ci"][0], 0.5) && close(&reach["iob"]["ft_ci"][1], 0.5));
    assert!(close(&json["average"]["iob"], 0.5), "{json}");
    assert!(json["average"].get("sac").is_none());

    // Where training stood at the end: every row logs α 0.2 and entropy −3.5, no KL; the
    // three finished IOB runs share one α, so ρ(α, AUC) has no order to rank.
    let end = &json["end_state"];
    let iob_end = &end["tasks"]["push-v3"]["iob"];
    assert_eq!(iob_end["runs"], 3, "{end}");
    assert!(close(&iob_end["alpha"], 0.2) && close(&iob_end["late_alpha"], 0.2));
    assert!(
        close(&iob_end["entropy"], -3.5) && iob_end["kl"].is_null(),
        "{end}"
    );
    assert_eq!(end["ranks"]["push-v3"]["runs"], 3);
    assert!(
        end["ranks"]["push-v3"]["late_alpha_vs_auc"].is_null(),
        "{end}"
    );

    assert!(stderr.contains("push-v3/iob/seed-4"), "{stderr}");
    let left_out = json["left_out"].as_array().unwrap();
    assert_eq!(left_out.len(), 1);
    assert!(
        left_out[0]["reason"]
            .as_str()
            .unwrap()
            .contains("step 100 of 300")
    );

    // Reproducible: the same folder gives the same intervals.
    let again = iob()
        .arg("report")
        .arg(dir.path())
        .arg("--json")
        .output()
        .unwrap();
    assert_eq!(again.stdout, out.stdout);
}

#[test]
fn report_reads_only_the_selected_seeds_and_methods() {
    let dir = tempfile::tempdir().unwrap();
    write_runs(dir.path());
    let root = dir.path().as_os_str();
    // Seeds 1-2: push-v3 sac (0 + 0.2 + 0.4) / 3 and 0.3, iob 0.6 and 0.65; the unfinished
    // seed 4 is not selected, so not left out either.
    let json = report_json(&[
        root,
        "--seed".as_ref(),
        "1".as_ref(),
        "--seed".as_ref(),
        "2".as_ref(),
    ]);
    let push = &json["tasks"]["push-v3"];
    assert_eq!(push["sac"]["seeds"], 2, "{push}");
    assert_eq!(push["iob"]["seeds"], 2, "{push}");
    assert!(close(&push["sac"]["auc"], 0.25), "{push}");
    assert!(close(&push["iob"]["auc"], 0.625), "{push}");
    assert!(json["left_out"].as_array().unwrap().is_empty(), "{json}");
    // A method list keeps the reference: FT is still defined.
    let json = report_json(&[root, "--method".as_ref(), "iob".as_ref()]);
    assert!(close(&json["tasks"]["push-v3"]["iob"]["ft"], 0.5), "{json}");
    assert_eq!(json["tasks"]["push-v3"]["sac"]["seeds"], 3, "{json}");
    let json = report_json(&[root, "--method".as_ref(), "sac".as_ref()]);
    assert!(json["tasks"]["push-v3"].get("iob").is_none(), "{json}");
    assert!(json["average"].as_object().unwrap().is_empty(), "{json}");
}

#[test]
fn report_versus_gives_the_difference_of_forward_transfer_with_its_interval() {
    let dir = tempfile::tempdir().unwrap();
    write_runs(dir.path());
    // cup: push-v3 AUCs 0.3/0.45/0.6 (mean 0.45, FT 0.15/0.7), reach-v3 0.625 ×3 (FT 0.25).
    for seed in 1..=3 {
        let push = 0.15 * seed as f64 + 0.15;
        write_run(dir.path(), "push-v3", "cup", seed, &[push, push, push]);
        write_run(dir.path(), "reach-v3", "cup", seed, &[0.5, 0.625, 0.75]);
    }
    let root = dir.path().as_os_str();
    let json = report_json(&[root, "--versus".as_ref(), "cup".as_ref()]);
    let versus = &json["versus"];
    assert_eq!(versus["baseline"], "cup");
    let reach = &versus["tasks"]["reach-v3"]["iob"];
    // No spread on reach-v3: every resample gives 0.5 − 0.25.
    assert!(close(&reach["difference"], 0.25), "{reach}");
    assert!(
        close(&reach["ci"][0], 0.25) && close(&reach["ci"][1], 0.25),
        "{reach}"
    );
    assert!(close(&reach["above_zero"], 1.0), "{reach}");
    let push = &versus["tasks"]["push-v3"]["iob"];
    let expected = 0.5 - 0.15 / 0.7;
    assert!(close(&push["difference"], expected), "{push}");
    let (lo, hi) = (
        push["ci"][0].as_f64().unwrap(),
        push["ci"][1].as_f64().unwrap(),
    );
    assert!(lo < expected && expected < hi, "{push}");
    let average = &versus["average"]["iob"];
    assert!(
        close(&average["difference"], (expected + 0.25) / 2.0),
        "{average}"
    );
    assert_eq!(average["tasks"], 2);
    // The baseline is not compared with itself, and the report's own numbers stay.
    assert!(versus["average"].get("cup").is_none(), "{versus}");
    assert!(
        close(&json["tasks"]["reach-v3"]["cup"]["ft"], 0.25),
        "{json}"
    );

    let out = dir.path().join("out");
    let status = iob()
        .args([
            "report".as_ref(),
            root,
            "--versus".as_ref(),
            "cup".as_ref(),
            "--out".as_ref(),
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let md = fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## FT minus `cup`'s"), "{md}");
    assert!(
        md.contains("| reach-v3 | +0.250 [+0.250, +0.250] p>0 1.00 |"),
        "{md}"
    );

    for (baseline, says) in [("sac", "reference method"), ("haar", "no task has")] {
        let out = iob()
            .args([
                "report".as_ref(),
                root,
                "--json".as_ref(),
                "--versus".as_ref(),
                baseline.as_ref(),
            ])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && stderr.contains(says), "{stderr}");
    }
}

#[test]
fn report_writes_markdown_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    write_runs(dir.path());
    let report_dir = dir.path().join("out");
    let out = iob()
        .arg("report")
        .arg(dir.path())
        .arg("--out")
        .arg(&report_dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    let md = fs::read_to_string(report_dir.join("report.md")).unwrap();
    assert_eq!(stdout, md);
    assert!(md.contains("| Task | iob |"), "{md}");
    assert!(md.contains("| reach-v3 | 0.50 [0.50, 0.50] |"), "{md}");
    assert!(md.contains("| push-v3 | 0.50 ["), "{md}");
    assert!(md.contains("| **Avg** | 0.50 ["), "{md}");
    assert!(
        md.contains("| push-v3 | 0.300 (3 seeds) | 0.650 (3 seeds) |"),
        "{md}"
    );
    assert!(md.contains("push-v3/iob/seed-4"), "{md}");
    assert!(md.contains("## Training state at the end"), "{md}");
    assert!(
        md.contains("| push-v3 | iob | 3 | 0.200 (0.200–0.200) | 0.200 | -3.50 | – | – |"),
        "{md}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&fs::read(report_dir.join("report.json")).unwrap()).unwrap();
    assert!(close(&json["average"]["iob"], 0.5));

    for name in ["learning_curves", "guidance_fractions"] {
        // Two panels side by side (two tasks; one method with guidance), 560x400 each.
        let png = fs::File::open(report_dir.join(format!("{name}.png"))).unwrap();
        let reader = png::Decoder::new(std::io::BufReader::new(png))
            .read_info()
            .unwrap();
        assert_eq!(
            (reader.info().width, reader.info().height),
            (1120, 400),
            "{name}"
        );
        let svg = fs::read_to_string(report_dir.join(format!("{name}.svg"))).unwrap();
        assert!(
            svg.starts_with("<svg") || svg.starts_with("<?xml"),
            "{name}"
        );
        assert!(
            svg.contains("<svg") && svg.trim_end().ends_with("</svg>"),
            "{name}"
        );
    }
    let curves = fs::read_to_string(report_dir.join("learning_curves.svg")).unwrap();
    assert!(curves.contains("push-v3") && curves.contains("iob") && curves.contains("env steps"));
    let guidance = fs::read_to_string(report_dir.join("guidance_fractions.svg")).unwrap();
    assert!(guidance.contains("reach-v3 / iob") && guidance.contains("target"));
}

#[test]
fn report_of_a_missing_folder_is_a_clear_error() {
    let out = iob()
        .args(["report", "/nonexistent/runs", "--json"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("/nonexistent/runs") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn reference_runs_can_come_from_another_folder() {
    // A variant grid holds only IOB runs; its SAC runs are those of the main grid.
    let main = tempfile::tempdir().unwrap();
    write_runs(main.path());
    let variant = tempfile::tempdir().unwrap();
    for seed in 1..=3 {
        write_run(variant.path(), "push-v3", "iob", seed, &[0.9, 0.9, 0.9]);
    }
    // A SAC run in the variant folder is replaced by the reference folder's runs.
    write_run(variant.path(), "push-v3", "sac", 1, &[1.0, 1.0, 1.0]);
    let json = report_json(&[
        variant.path().as_os_str(),
        "--reference-dir".as_ref(),
        main.path().as_os_str(),
    ]);
    let push = &json["tasks"]["push-v3"];
    assert!(close(&push["sac"]["auc"], 0.3), "{push}");
    assert_eq!(push["sac"]["seeds"], 3);
    assert!(close(&push["iob"]["auc"], 0.9), "{push}");
    assert!(close(&push["iob"]["ft"], 0.6 / 0.7), "{push}");
    // Only the variant's tasks: reach-v3 exists only in the main folder.
    assert!(json["tasks"].get("reach-v3").is_none(), "{json}");
}
