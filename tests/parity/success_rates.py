#!/usr/bin/env python3
"""Scripted-policy success rates: the Rust Meta-World port against Python Meta-World 3.1.1.

For each task it runs the task's scripted policy for N episodes with random resets (each
episode ends at the first success or after 500 steps; actions clipped to [-1, 1], as
`metaworld.evaluation` does with `terminate_on_success`):
  - in Python Meta-World on MuJoCo 3.17 (the port's engine; patched like parity.py),
  - in Rust, through `iob env rollout --policy scripted --episodes N --seed S --json`,
  - optionally (--reference-python) in Python Meta-World on its own pinned MuJoCo 3.3.0,
    unpatched: that engine cannot agree step by step with 3.17, so it is compared
    statistically only (success rates, per-episode return mean/std, two-sample KS).
The Rust and Python episodes draw different goals (different RNGs), so their figures differ
by sampling noise; the report gives Wilson 95% intervals and a two-proportion z-test p-value
for each success-rate difference. Python 3.17 and 3.3.0 draw the same goals (both seed
numpy's global RNG the same way), so their episodes are paired.

Run with the main venv python (`make parity`, `make parity-reference`):
    $VENV/bin/python tests/parity/success_rates.py --iob target/release/iob --episodes 200
    $VENV/bin/python tests/parity/success_rates.py --reference-python "$(bash deploy/setup.sh --print-reference-python)"

Exit status: 0 when every |Rust - Python 3.17| success rate is within --tolerance (0.1),
1 otherwise, 2 on a setup error. The 3.3.0 column is informational and never fails.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

HERE = os.path.dirname(os.path.abspath(__file__))
MAX_STEPS = 500  # SawyerXYZEnv.max_path_length, fixed in both implementations


# ----------------------------------------------------------------------------------------
# Worker: one task's episodes in the running Python (imported only in worker mode, so the
# driver needs neither mujoco nor metaworld).


def python_episodes(task: str, episodes: int, seed: int, patch: bool) -> dict:
    """Runs `episodes` scripted episodes of `task`; returns per-episode success and return."""
    import warnings

    import mujoco
    import numpy as np

    warnings.filterwarnings("ignore")  # the scripted policies warn about their gains
    if patch:
        sys.path.insert(0, HERE)
        from parity import patch_reset_mocap_welds

        patch_reset_mocap_welds()
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS
    from metaworld.policies import ENV_POLICY_MAP

    env = ALL_V3_ENVIRONMENTS[task]()
    # As the MT benchmarks' tasks do: goal observable, task set; but a fresh random goal at
    # every reset (unfrozen rand_vec drawn from numpy's global RNG), as `iob env rollout`.
    env._partially_observable = False
    del env.sawyer_observation_space  # recomputed with the goal bounds
    env._set_task_called = True
    env._freeze_rand_vec = False
    np.random.seed(seed)
    policy = ENV_POLICY_MAP[task]()
    successes, returns, lengths = [], [], []
    for _ in range(episodes):
        obs, _ = env.reset()
        total, success, t = 0.0, False, 0
        for t in range(1, MAX_STEPS + 1):
            action = np.clip(policy.get_action(obs), -1.0, 1.0)
            obs, reward, _terminated, truncated, info = env.step(action)
            total += float(reward)
            if info["success"] > 0:
                success = True
                break
            if truncated:
                break
        successes.append(success)
        returns.append(total)
        lengths.append(t)
    env.close()
    return {
        "task": task,
        "mujoco": mujoco.__version__,
        "successes": successes,
        "returns": returns,
        "lengths": lengths,
    }


# ----------------------------------------------------------------------------------------
# Statistics (no scipy needed).


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score 95% interval for k successes in n trials."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def two_proportion_p(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided p-value of the pooled two-proportion z-test (1.0 when both rates are 0 or 1)."""
    pooled = (k1 + k2) / (n1 + n2)
    se = math.sqrt(pooled * (1 - pooled) * (1 / n1 + 1 / n2))
    if se == 0:
        return 1.0
    z = (k1 / n1 - k2 / n2) / se
    return math.erfc(abs(z) / math.sqrt(2))


def mean_std(xs: list[float]) -> tuple[float, float]:
    n = len(xs)
    mean = sum(xs) / n
    var = sum((x - mean) ** 2 for x in xs) / (n - 1) if n > 1 else 0.0
    return mean, math.sqrt(var)


def ks_2samp(a: list[float], b: list[float]) -> tuple[float, float]:
    """Two-sample Kolmogorov-Smirnov statistic D and its asymptotic two-sided p-value."""
    a, b = sorted(a), sorted(b)
    n, m = len(a), len(b)
    i = j = 0
    d = 0.0
    while i < n and j < m:
        x = min(a[i], b[j])
        while i < n and a[i] <= x:
            i += 1
        while j < m and b[j] <= x:
            j += 1
        d = max(d, abs(i / n - j / m))
    en = math.sqrt(n * m / (n + m))
    lam = (en + 0.12 + 0.11 / en) * d
    # Kolmogorov distribution tail, Q_KS(lam) = 2 sum (-1)^(k-1) exp(-2 k^2 lam^2).
    p = 2 * sum((-1) ** (k - 1) * math.exp(-2 * k * k * lam * lam) for k in range(1, 101))
    return d, min(1.0, max(0.0, p)) if lam > 0 else 1.0


# ----------------------------------------------------------------------------------------
# Driver.


def run_python(python: str, task: str, episodes: int, seed: int, patch: bool) -> dict:
    cmd = [python, os.path.abspath(__file__), "--worker", task, "--episodes", str(episodes),
           "--seed", str(seed)]
    if patch:
        cmd.append("--patch")
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"{python} failed on {task}: {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_rust(iob: str, task: str, episodes: int, seed: int) -> dict:
    proc = subprocess.run(
        [iob, "env", "rollout", "--task", task, "--policy", "scripted", "--episodes",
         str(episodes), "--seed", str(seed), "--json"],
        capture_output=True, text=True,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"iob env rollout failed on {task}: {proc.stderr.strip()}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def summarize_python(run: dict) -> dict:
    n = len(run["successes"])
    k = sum(run["successes"])
    mean, std = mean_std(run["returns"])
    return {
        "mujoco": run["mujoco"],
        "episodes": n,
        "successes": k,
        "success_rate": k / n,
        "success_ci95": wilson(k, n),
        "mean_return": mean,
        "std_return": std,
        "mean_length": sum(run["lengths"]) / n,
    }


def task_report(task: str, n: int, rust: dict, py: dict, ref: dict | None) -> dict:
    p = summarize_python(py)
    k_rust = round(rust["success_rate"] * rust["episodes"])
    r = {
        "episodes": rust["episodes"],
        "successes": k_rust,
        "success_rate": rust["success_rate"],
        "success_ci95": wilson(k_rust, rust["episodes"]),
        "mean_return": rust["mean_return"],
    }
    diff = r["success_rate"] - p["success_rate"]
    # `iob env rollout` prints only the mean return; its standard error is approximated with
    # Python's per-episode std (the same policy on the same task).
    se_ret = p["std_return"] * math.sqrt(1 / r["episodes"] + 1 / p["episodes"])
    out = {
        "rust": r,
        "python": p,
        "rust_minus_python": {
            "success_rate": diff,
            "success_p_value": two_proportion_p(k_rust, r["episodes"], p["successes"], p["episodes"]),
            "mean_return": r["mean_return"] - p["mean_return"],
            "mean_return_z_approx": (r["mean_return"] - p["mean_return"]) / se_ret if se_ret > 0 else 0.0,
        },
    }
    if ref is not None:
        q = summarize_python(ref)
        d, ks_p = ks_2samp(py["returns"], ref["returns"])
        paired_disagree = sum(a != b for a, b in zip(py["successes"], ref["successes"]))
        out["reference"] = q
        out["reference_minus_python"] = {
            "success_rate": q["success_rate"] - p["success_rate"],
            "success_p_value": two_proportion_p(q["successes"], q["episodes"], p["successes"], p["episodes"]),
            "mean_return": q["mean_return"] - p["mean_return"],
            "std_return": q["std_return"] - p["std_return"],
            "ks_return": d,
            "ks_p_value": ks_p,
            # Same goals on both engines: episodes where one succeeded and the other did not.
            "paired_success_disagreements": paired_disagree,
        }
        d_rr = r["success_rate"] - q["success_rate"]
        out["rust_minus_reference"] = {
            "success_rate": d_rr,
            "success_p_value": two_proportion_p(k_rust, r["episodes"], q["successes"], q["episodes"]),
            "mean_return": r["mean_return"] - q["mean_return"],
        }
    return out


def print_table(report: dict) -> None:
    tasks = report["tasks"]
    has_ref = any("reference" in t for t in tasks.values())
    print(f"scripted policy, {report['episodes']} episodes per task (seed {report['seed']}), "
          f"<= {MAX_STEPS} steps, stop at first success")
    head = f"{'task':<20}{'rust':>7}{'py3.17':>8}"
    if has_ref:
        head += f"{'py3.3.0':>9}"
    head += f"{'rust-py':>9}{'p':>7}"
    if has_ref:
        head += f"{'ref-py':>8}{'p':>7}"
    head += f"{'ret rust':>10}{'ret py':>9}"
    if has_ref:
        head += f"{'ret ref':>9}{'std py':>8}{'std ref':>8}{'KS D':>7}{'KS p':>7}{'pair!=':>7}"
    print(head + f"{'':>6}")
    for task, t in tasks.items():
        r, p, d = t["rust"], t["python"], t["rust_minus_python"]
        line = f"{task:<20}{r['success_rate']:>7.3f}{p['success_rate']:>8.3f}"
        if has_ref:
            line += f"{t['reference']['success_rate']:>9.3f}"
        line += f"{d['success_rate']:>+9.3f}{d['success_p_value']:>7.2f}"
        if has_ref:
            e = t["reference_minus_python"]
            line += f"{e['success_rate']:>+8.3f}{e['success_p_value']:>7.2f}"
        line += f"{r['mean_return']:>10.1f}{p['mean_return']:>9.1f}"
        if has_ref:
            q, e = t["reference"], t["reference_minus_python"]
            line += (f"{q['mean_return']:>9.1f}{p['std_return']:>8.1f}{q['std_return']:>8.1f}"
                     f"{e['ks_return']:>7.3f}{e['ks_p_value']:>7.2f}{e['paired_success_disagreements']:>7d}")
        line += f"{'ok' if t['pass'] else 'FAIL':>6}"
        print(line)
    print(f"pass: |rust - py3.17| success rate <= {report['tolerance']:g} on every task. "
          "p: two-proportion z-test (rust and py draw different goals: differences are "
          "sampling noise unless p is small).")
    if has_ref:
        print("py3.3.0: Meta-World 3.1.1 on its pinned MuJoCo 3.3.0, unpatched, same goals as "
              "py3.17 (pair!=: episodes whose success differs); KS: two-sample KS on per-episode "
              "returns, py3.17 vs py3.3.0. Informational: never fails.")


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="Python episodes seed numpy's global RNG with --seed; Rust seeds its env RNG "
        "with --seed. Every run with the same arguments gives the same figures.",
    )
    parser.add_argument("--iob", default="target/release/iob", help="path of the iob binary (default: %(default)s)")
    parser.add_argument("--tasks", nargs="*", help="tasks (default: all of `iob env list`); `a b` or `a,b`")
    parser.add_argument("--episodes", type=int, default=200, help="episodes per task and side (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of both sides (default: %(default)s)")
    parser.add_argument("--tolerance", type=float, default=0.1,
                        help="largest allowed |rust - py3.17| success rate (default: %(default)s)")
    parser.add_argument("--python", default=sys.executable,
                        help="python with metaworld 3.1.1 on MuJoCo 3.17 (default: this one)")
    parser.add_argument("--reference-python", metavar="PATH",
                        help="python with metaworld 3.1.1 on its pinned MuJoCo 3.3.0 "
                        "(`bash deploy/setup.sh --print-reference-python`): adds the 3.3.0 column")
    parser.add_argument("--jobs", type=int, default=1, help="tasks run in parallel (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")
    parser.add_argument("--worker", metavar="TASK", help=argparse.SUPPRESS)
    parser.add_argument("--patch", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.worker:
        print(json.dumps(python_episodes(args.worker, args.episodes, args.seed, args.patch)))
        return 0

    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if not os.path.exists(args.iob):
        print(f"error: {args.iob} not found; build it with `cargo build --release --bins`", file=sys.stderr)
        return 2
    for python in [args.python] + ([args.reference_python] if args.reference_python else []):
        if not os.path.exists(python):
            print(f"error: {python} not found; run `make setup` (or `bash deploy/setup.sh --reference`)",
                  file=sys.stderr)
            return 2
    tasks = args.tasks
    if not tasks:
        listed = subprocess.run([args.iob, "env", "list"], capture_output=True, text=True, check=True)
        tasks = listed.stdout.split()
    tasks = [t for arg in tasks for t in arg.split(",") if t]

    def one(task: str) -> tuple[str, dict]:
        rust = run_rust(args.iob, task, args.episodes, args.seed)
        py = run_python(args.python, task, args.episodes, args.seed, patch=True)
        if not py["mujoco"].startswith("3.17"):
            raise RuntimeError(f"{args.python} runs MuJoCo {py['mujoco']}, expected 3.17")
        ref = None
        if args.reference_python:
            ref = run_python(args.reference_python, task, args.episodes, args.seed, patch=False)
            if not ref["mujoco"].startswith("3.3."):
                raise RuntimeError(f"{args.reference_python} runs MuJoCo {ref['mujoco']}, expected 3.3.0")
        t = task_report(task, args.episodes, rust, py, ref)
        t["pass"] = abs(t["rust_minus_python"]["success_rate"]) <= args.tolerance + 1e-12
        return task, t

    try:
        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            results = dict(pool.map(one, tasks))
    except RuntimeError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    report = {"episodes": args.episodes, "seed": args.seed, "max_steps": MAX_STEPS,
              "tolerance": args.tolerance, "tasks": results,
              "pass": all(t["pass"] for t in results.values())}
    if args.json:
        print(json.dumps(report))
    else:
        print_table(report)
    return 0 if report["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
