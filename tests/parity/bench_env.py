#!/usr/bin/env python3
"""Env speed table: the Rust Meta-World port against Python Meta-World 3.1.1 (`make bench-env`).

For each task and round it runs `iob env bench` (Rust env steps/s and bare-physics steps/s,
one thread) and then tests/parity/bench_python.py (Python Meta-World on MuJoCo 3.17, one
core), interleaved task by task so both see the same machine load, and reports the median of
the rounds with the ratios Rust/Python (target >= 8) and Rust/physics (target >= 0.85).
Both sides step random actions and time only the step calls. The load averages before and
after are printed: the figures mean little on a busy machine (--max-load waits for a quiet one).
    $VENV/bin/python tests/parity/bench_env.py --iob target/release/iob --rounds 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
RUST_TARGET = 8.0
PHYSICS_TARGET = 0.85


def load() -> float:
    return os.getloadavg()[0]


def rust_bench(iob: str, task: str, steps: int, seed: int) -> dict:
    out = subprocess.run([iob, "env", "bench", "--task", task, "--steps", str(steps), "--seed", str(seed), "--json"],
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def python_bench(python: str, task: str, steps: int, seed: int) -> float:
    out = subprocess.run([python, os.path.join(HERE, "bench_python.py"), "--tasks", task, "--steps", str(steps),
                          "--seed", str(seed)], capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])["python_steps_per_sec"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("--iob", default="target/release/iob", help="path of the iob binary (default: %(default)s)")
    parser.add_argument("--python", default=sys.executable,
                        help="python with metaworld 3.1.1 on MuJoCo 3.17 (default: this one)")
    parser.add_argument("--tasks", nargs="*", help="tasks (default: all of `iob env list`); `a b` or `a,b`")
    parser.add_argument("--rounds", type=int, default=3, help="runs per task and side; the median is reported (default: %(default)s)")
    parser.add_argument("--rust-steps", type=int, default=20000, help="steps per Rust run (default: %(default)s)")
    parser.add_argument("--python-steps", type=int, default=3000, help="steps per Python run (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of goals and actions (default: %(default)s)")
    parser.add_argument("--max-load", type=float, default=None,
                        help="before each task, wait (up to --max-wait s) until the 1-minute load average is below this")
    parser.add_argument("--max-wait", type=float, default=300, help="see --max-load (default: %(default)s s)")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")
    args = parser.parse_args()

    if not os.path.exists(args.iob):
        print(f"error: {args.iob} not found; build it with `cargo build --release --bins`", file=sys.stderr)
        return 2
    tasks = args.tasks
    if not tasks:
        listed = subprocess.run([args.iob, "env", "list"], capture_output=True, text=True, check=True)
        tasks = listed.stdout.split()
    tasks = [t for arg in tasks for t in arg.split(",") if t]

    load_before = os.getloadavg()
    runs: dict[str, dict[str, list[float]]] = {t: {"rust": [], "physics": [], "python": [], "load": []} for t in tasks}
    for r in range(args.rounds):
        for task in tasks:
            if args.max_load is not None:
                deadline = time.monotonic() + args.max_wait
                while load() >= args.max_load and time.monotonic() < deadline:
                    time.sleep(5)
            # Alternate which side goes first from round to round.
            order = ("rust", "python") if r % 2 == 0 else ("python", "rust")
            runs[task]["load"].append(load())
            for side in order:
                if side == "rust":
                    b = rust_bench(args.iob, task, args.rust_steps, args.seed + r)
                    runs[task]["rust"].append(b["steps_per_sec"])
                    runs[task]["physics"].append(b["physics_steps_per_sec"])
                else:
                    runs[task]["python"].append(python_bench(args.python, task, args.python_steps, args.seed + r))
    load_after = os.getloadavg()

    rows = {}
    for task, v in runs.items():
        rust, physics, python = (statistics.median(v[k]) for k in ("rust", "physics", "python"))
        rows[task] = {
            "rust_steps_per_sec": rust,
            "physics_steps_per_sec": physics,
            "python_steps_per_sec": python,
            "rust_over_python": rust / python,
            "rust_over_physics": rust / physics,
            # The ratio an env with no overhead beyond physics would reach over Python.
            "physics_over_python": physics / python,
            "runs": v,
        }
    report = {
        "rounds": args.rounds,
        "rust_steps": args.rust_steps,
        "python_steps": args.python_steps,
        "load_before": load_before,
        "load_after": load_after,
        "cpus": os.cpu_count(),
        "targets": {"rust_over_python": RUST_TARGET, "rust_over_physics": PHYSICS_TARGET},
        "tasks": rows,
    }
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"median of {args.rounds} runs per task (Rust {args.rust_steps} steps, Python {args.python_steps} steps, "
          f"one thread each); load average before {load_before[0]:.2f}, after {load_after[0]:.2f} "
          f"on {os.cpu_count()} CPUs")
    print(f"{'task':<20}{'rust steps/s':>13}{'physics':>10}{'python':>9}{'rust/py':>9}{'rust/phys':>10}"
          f"{'phys/py':>9}")
    for task, row in rows.items():
        print(f"{task:<20}{row['rust_steps_per_sec']:>13.0f}{row['physics_steps_per_sec']:>10.0f}"
              f"{row['python_steps_per_sec']:>9.0f}{row['rust_over_python']:>8.1f}x{row['rust_over_physics']:>10.2f}"
              f"{row['physics_over_python']:>8.1f}x")
    print(f"targets: rust/py >= {RUST_TARGET:g}x, rust/phys >= {PHYSICS_TARGET:g}. physics: bare mj_step x frame_skip "
          "on the same model and actions, no env logic; phys/py: the most any port could gain over Python.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
