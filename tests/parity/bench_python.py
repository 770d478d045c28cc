#!/usr/bin/env python3
"""Steps per second of Python Meta-World 3.1.1 (MuJoCo 3.17, patched like parity.py).

The Python counterpart of `iob env bench`: one bare env per task (no gymnasium wrappers),
uniform random actions in [-1, 1]^4 from a seeded numpy Generator, a random reset (unfrozen
rand_vec) every 500 steps; only the `env.step` calls are timed, resets are not. Runs on one
core: OMP/MKL/OpenBLAS threads are set to 1 for this process before numpy loads.

Prints one JSON line per task: {"task", "steps", "python_steps_per_sec"}.
    $VENV/bin/python tests/parity/bench_python.py --tasks push-v3 reach-v3 --steps 5000
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ALL_TASKS = (
    "reach-v3 push-v3 pick-place-v3 push-wall-v3 pick-place-wall-v3 push-back-v3 "
    "drawer-close-v3 hammer-v3 peg-insert-side-v3 shelf-place-v3 coffee-button-v3"
).split()


def bench(task: str, steps: int, seed: int) -> float:
    import numpy as np
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    env = ALL_V3_ENVIRONMENTS[task]()
    env._partially_observable = False
    del env.sawyer_observation_space
    env._set_task_called = True
    env._freeze_rand_vec = False
    np.random.seed(seed)  # the reset goals
    rng = np.random.default_rng(seed)  # the actions
    actions = rng.uniform(-1.0, 1.0, size=(steps, 4))
    clock = time.perf_counter
    elapsed = 0.0
    t = 0
    while t < steps:
        env.reset()
        for _ in range(min(env.max_path_length, steps - t)):
            action = actions[t]
            start = clock()
            env.step(action)
            elapsed += clock() - start
            t += 1
    env.close()
    return steps / elapsed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("--tasks", nargs="*", help="tasks (default: the 11 ported v3 tasks); `a b` or `a,b`")
    parser.add_argument("--steps", type=int, default=5000, help="timed steps per task (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of goals and actions (default: %(default)s)")
    args = parser.parse_args()
    tasks = [t for arg in (args.tasks or ALL_TASKS) for t in arg.split(",") if t]

    import warnings

    warnings.filterwarnings("ignore")
    sys.path.insert(0, HERE)
    from parity import patch_reset_mocap_welds

    patch_reset_mocap_welds()
    for task in tasks:
        rate = bench(task, args.steps, args.seed)
        print(json.dumps({"task": task, "steps": args.steps, "python_steps_per_sec": rate}), flush=True)
    return 0


if __name__ == "__main__":
    # One core: the BLAS thread pools read these when numpy is first imported (below, in
    # `bench`), so setting them here affects this process only.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    sys.exit(main())
