#!/usr/bin/env python3
"""Parity harness: the Rust Meta-World port (`iob env replay`) against Python metaworld 3.1.1.

For each task and seed it draws a rand_vec the way the benchmarks do (an unfrozen reset
after `np.random.seed(seed)`), builds an action sequence from the task's Python scripted
policy plus Gaussian noise (so the gripper reaches, touches and moves objects), runs it in
Python and through `iob env replay`, and compares reset observation, per-step
observations, rewards and every info field.

Run with the venv python (`make parity`):
    $VENV/bin/python tests/parity/parity.py --iob target/release/iob --seeds 20 --steps 200

The Python reference runs on MuJoCo 3.17 with one patch: `reset_mocap_welds` writes its 11
weld values into the first 11 of the 12 `eq_data` slots (MuJoCo 3.3's rows had 11).
Exit status: 0 when every task is within tolerance, 1 otherwise, 2 on a setup error.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import warnings

import numpy as np

# Tolerances. obs and reward: the EnvPool C++ port matches official 3.1.1 to these, and both
# sides here run the same MuJoCo build with the same operation order, so real deviations are
# ~1e-15; anything above is a porting bug. The info fields are distances and reward terms
# computed like the reward, so they get the reward's tolerance.
OBS_TOL = 1e-8
REWARD_TOL = 1e-6
INFO_TOL = 1e-6
INFO_FIELDS = (
    "success",
    "near_object",
    "grasp_success",
    "grasp_reward",
    "in_place_reward",
    "obj_to_target",
    "unscaled_reward",
)


def patch_reset_mocap_welds() -> None:
    """Make metaworld 3.1.1 (written for MuJoCo 3.3) run on MuJoCo 3.17."""
    import mujoco
    from metaworld.sawyer_xyz_env import SawyerMocapBase

    def reset_mocap_welds(self) -> None:
        if self.model.nmocap > 0 and self.model.eq_data is not None:
            for i in range(self.model.eq_data.shape[0]):
                if self.model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
                    self.model.eq_data[i][:11] = np.array(
                        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0]
                    )

    SawyerMocapBase.reset_mocap_welds = reset_mocap_welds


def python_episode(task: str, seed: int, steps: int, noise: float) -> dict:
    """Runs one episode in Python; returns the rand_vec, actions and what Python saw."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS
    from metaworld.policies import ENV_POLICY_MAP

    env = ALL_V3_ENVIRONMENTS[task]()
    # As the MT benchmarks' tasks do: goal observable, task set.
    env._partially_observable = False
    del env.sawyer_observation_space  # recomputed with the goal bounds
    env._set_task_called = True
    # Draw the rand_vec like `metaworld._make_tasks`: an unfrozen reset under np.random.seed.
    env._freeze_rand_vec = False
    np.random.seed(seed)
    env.reset()
    rand_vec = np.array(env._last_rand_vec, dtype=np.float64).copy()
    # Then replay it frozen, as `set_task` does.
    env._freeze_rand_vec = True
    env._last_rand_vec = rand_vec.copy()
    obs, _ = env.reset()
    reset_obs = obs.copy()

    policy = ENV_POLICY_MAP[task]()
    rng = np.random.default_rng(seed)
    actions, records = [], []
    for _ in range(steps):
        # Unclipped: the env clips xyz itself and passes the raw grab effort on.
        action = np.asarray(policy.get_action(obs), dtype=np.float64) + rng.normal(0.0, noise, 4)
        obs, reward, terminated, truncated, info = env.step(action)
        actions.append([float(a) for a in action])
        records.append(
            {
                "obs": np.asarray(obs, dtype=np.float64).copy(),
                "reward": float(reward),
                "truncated": bool(truncated),
                "info": {k: float(info[k]) for k in INFO_FIELDS},
            }
        )
    env.close()
    return {
        "rand_vec": [float(v) for v in rand_vec],
        "actions": actions,
        "reset_obs": reset_obs,
        "records": records,
    }


def rust_episode(iob: str, task: str, rand_vec: list, actions: list) -> list[dict]:
    """Runs `iob env replay` on the episode; returns its parsed JSON lines."""
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump({"task": task, "rand_vec": rand_vec, "actions": actions}, f)
        path = f.name
    try:
        proc = subprocess.run(
            [iob, "env", "replay", "--input", path], capture_output=True, text=True
        )
    finally:
        os.unlink(path)
    if proc.returncode != 0:
        raise RuntimeError(f"iob env replay failed for {task}: {proc.stderr.strip()}")
    return [json.loads(line) for line in proc.stdout.splitlines()]


def compare(task: str, seed: int, py: dict, rust: list[dict], dev: dict) -> None:
    """Folds one episode's deviations into `dev` (max abs deviation per quantity)."""
    steps = len(py["records"])
    if len(rust) != steps + 1:
        raise RuntimeError(f"{task} seed {seed}: iob printed {len(rust)} lines, expected {steps + 1}")

    def fold(key: str, value: float) -> None:
        dev[key] = max(dev.get(key, 0.0), value)

    fold("reset_obs", float(np.max(np.abs(np.asarray(rust[0]["obs"]) - py["reset_obs"]))))
    for rec, line in zip(py["records"], rust[1:]):
        fold("obs", float(np.max(np.abs(np.asarray(line["obs"]) - rec["obs"]))))
        fold("reward", abs(line["reward"] - rec["reward"]))
        for k in INFO_FIELDS:
            fold(k, abs(float(line["info"][k]) - rec["info"][k]))
        dev["success_total"] = dev.get("success_total", 0) + 1
        dev["success_agree"] = dev.get("success_agree", 0) + int(
            bool(line["success"]) == (rec["info"]["success"] > 0)
        )
        dev["truncated_mismatch"] = dev.get("truncated_mismatch", 0) + int(
            bool(line["truncated"]) != rec["truncated"]
        )
        # Coverage: how often Python saw success and a grasp (the contact-force path).
        dev["py_successes"] = dev.get("py_successes", 0) + int(rec["info"]["success"] > 0)
        dev["py_grasps"] = dev.get("py_grasps", 0) + int(rec["info"]["grasp_success"] > 0)


def check(dev: dict) -> list[str]:
    """The ways `dev` breaks the tolerances (empty when it passes)."""
    failures = []
    for key, tol in [("reset_obs", OBS_TOL), ("obs", OBS_TOL), ("reward", REWARD_TOL)] + [
        (k, INFO_TOL) for k in INFO_FIELDS
    ]:
        if not dev.get(key, 0.0) <= tol:  # also catches NaN
            failures.append(f"{key} deviates by {dev.get(key)!r} > {tol:g}")
    if dev.get("success_agree") != dev.get("success_total"):
        failures.append(f"success agrees on {dev.get('success_agree')}/{dev.get('success_total')} steps")
    if dev.get("truncated_mismatch"):
        failures.append(f"truncated differs on {dev['truncated_mismatch']} steps")
    return failures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iob", default="target/release/iob", help="path of the iob binary")
    parser.add_argument("--tasks", nargs="*", help="tasks to check (default: all of `iob env list`)")
    parser.add_argument("--seeds", type=int, default=20, help="seeds per task (0..N-1)")
    parser.add_argument("--steps", type=int, default=200, help="steps per episode (>= 150)")
    parser.add_argument("--noise", type=float, default=0.3, help="std of the noise added to the scripted actions")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")
    args = parser.parse_args()

    if not os.path.exists(args.iob):
        print(f"error: {args.iob} not found; build it with `cargo build --release`", file=sys.stderr)
        return 2
    tasks = args.tasks
    if not tasks:
        listed = subprocess.run([args.iob, "env", "list"], capture_output=True, text=True, check=True)
        tasks = listed.stdout.split()
    # Accept `--tasks a,b` as well as `--tasks a b`.
    tasks = [t for arg in tasks for t in arg.split(",") if t]

    warnings.filterwarnings("ignore")  # the scripted policies warn about their gains
    patch_reset_mocap_welds()

    results = {}
    for task in tasks:
        dev: dict = {}
        for seed in range(args.seeds):
            py = python_episode(task, seed, args.steps, args.noise)
            rust = rust_episode(args.iob, task, py["rand_vec"], py["actions"])
            compare(task, seed, py, rust, dev)
        failures = check(dev)
        results[task] = {"seeds": args.seeds, "steps": args.steps, **dev, "pass": not failures, "failures": failures}

    if args.json:
        print(json.dumps({"tolerances": {"obs": OBS_TOL, "reward": REWARD_TOL, "info": INFO_TOL}, "tasks": results}))
    else:
        cols = ["reset_obs", "obs", "reward", *INFO_FIELDS]
        print(f"{'task':<20}" + "".join(f"{c[:14]:>15}" for c in cols)
              + f"{'success agree':>14}{'py succ':>9}{'py grasp':>9}{'':>6}")
        for task, r in results.items():
            agree = f"{r.get('success_agree', 0)}/{r.get('success_total', 0)}"
            print(
                f"{task:<20}"
                + "".join(f"{r.get(c, 0.0):>15.3e}" for c in cols)
                + f"{agree:>14}{r.get('py_successes', 0):>9}{r.get('py_grasps', 0):>9}"
                + f"{'ok' if r['pass'] else 'FAIL':>6}"
            )
            for failure in r["failures"]:
                print(f"  {task}: {failure}")
        print(f"tolerances: obs {OBS_TOL:g}, reward {REWARD_TOL:g}, info {INFO_TOL:g}; "
              f"{args.seeds} seeds x {args.steps} steps per task")
    return 0 if all(r["pass"] for r in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
