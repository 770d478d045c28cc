"""Write (observation, action) pairs from Meta-World's scripted policies, for parity tests.

The observations come from real Meta-World v3 environment rollouts: each episode resets
with a fresh random goal and object placement, then acts with the task's scripted policy
plus Gaussian noise, so that every phase of the policy (approach, grasp, carry, ...) is
visited. For every visited observation the noiseless `get_action` is recorded, and also
for moved copies of it ("probes", see `probes`) that land near the policy's thresholds.
The output is the same on every run for a given `--seed`.

Floats are written as the integer bit patterns of their IEEE-754 float64 value, so that
the Rust side reads back exactly what numpy computed (no decimal round trip).

The script also records which `return` lines of each policy's `_desired_pos` and
`_grab_effort` ran (via `sys.settrace`), so that a test can show which branches the
observations exercised.

Usage: make_policy_fixtures.py --out FILE [--tasks reach-v3,push-v3] [--seed 0]
       [--episodes 3] [--steps 150] [--noise 0.1]
"""

from __future__ import annotations

import argparse
import ast
import importlib.metadata
import inspect
import json
import sys
import time
import warnings

import mujoco
import numpy as np

import metaworld
import metaworld.policies as mw_policies
from metaworld.sawyer_xyz_env import SawyerMocapBase

# Meta-World task name -> scripted policy class.
POLICIES = {
    "reach-v3": mw_policies.SawyerReachV3Policy,
    "push-v3": mw_policies.SawyerPushV3Policy,
    "pick-place-v3": mw_policies.SawyerPickPlaceV3Policy,
    "hammer-v3": mw_policies.SawyerHammerV3Policy,
    "peg-insert-side-v3": mw_policies.SawyerPegInsertionSideV3Policy,
    "push-wall-v3": mw_policies.SawyerPushWallV3Policy,
    "pick-place-wall-v3": mw_policies.SawyerPickPlaceWallV3Policy,
    "push-back-v3": mw_policies.SawyerPushBackV3Policy,
    "shelf-place-v3": mw_policies.SawyerShelfPlaceV3Policy,
    "drawer-close-v3": mw_policies.SawyerDrawerCloseV3Policy,
    "coffee-button-v3": mw_policies.SawyerCoffeeButtonV3Policy,
}


# Rollouts rarely sit within a few millimetres of a policy's thresholds, so next to each
# rollout observation the script also records probes: copies of it moved on the fields
# that policies read (hand, gripper, object position, goal). Jointly, with Gaussian jitter
# at each of PROBE_SCALES (metres); and one coordinate at a time, by a uniform offset up
# to PROBE_OFFSET, which reaches a threshold in one quantity (say hand height) while the
# others keep the phase it applies in.
PROBE_SCALES = (0.003, 0.01, 0.03, 0.1)
SINGLE_COORDINATE_PROBES = 8
PROBE_OFFSET = 0.2
PROBED_FIELDS = np.r_[0:7, 36:39]


def probes(obs: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    """Copies of `obs` moved as described above."""
    moved = []
    for scale in PROBE_SCALES:
        probe = obs.copy()
        probe[PROBED_FIELDS] += rng.normal(0.0, scale, size=len(PROBED_FIELDS))
        moved.append(probe)
    for _ in range(SINGLE_COORDINATE_PROBES):
        probe = obs.copy()
        probe[rng.choice(PROBED_FIELDS)] += rng.uniform(-PROBE_OFFSET, PROBE_OFFSET)
        moved.append(probe)
    return moved


def _reset_mocap_welds_mujoco_3_17(self) -> None:
    """Meta-World 3.1.1's `reset_mocap_welds`, for MuJoCo >= 3.17.

    MuJoCo 3.17 stores 12 values per weld in `eq_data` where Meta-World writes 11; write
    the 11 and leave the 12th at its default.
    """
    if self.model.nmocap > 0 and self.model.eq_data is not None:
        for i in range(self.model.eq_data.shape[0]):
            if self.model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
                self.model.eq_data[i][:11] = np.array(
                    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0]
                )


SawyerMocapBase.reset_mocap_welds = _reset_mocap_welds_mujoco_3_17


def float_bits(values) -> list[int]:
    """The float64 bit pattern of each value (float32 actions widen exactly)."""
    return np.asarray(values, dtype=np.float64).view(np.uint64).tolist()


class BranchTracer:
    """Records which `return` lines of the policy's branch functions ran."""

    BRANCH_FUNCTIONS = ("_desired_pos", "_grab_effort")

    def __init__(self, policy_cls) -> None:
        self.filename = inspect.getsourcefile(policy_cls)
        tree = ast.parse(inspect.getsource(sys.modules[policy_cls.__module__]))
        self.return_lines: dict[int, str] = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef) and node.name in self.BRANCH_FUNCTIONS:
                for inner in ast.walk(node):
                    if isinstance(inner, ast.Return):
                        self.return_lines[inner.lineno] = node.name
        self.hit: set[int] = set()

    def __enter__(self) -> "BranchTracer":
        sys.settrace(self._trace_calls)
        return self

    def __exit__(self, *exc) -> None:
        sys.settrace(None)

    def _trace_calls(self, frame, event, arg):
        # Trace lines only inside the policy's own file; everything else runs untraced.
        if event == "call" and frame.f_code.co_filename == self.filename:
            return self._trace_lines
        return None

    def _trace_lines(self, frame, event, arg):
        if event == "line" and frame.f_lineno in self.return_lines:
            self.hit.add(frame.f_lineno)
        return self._trace_lines

    def missed(self) -> list[str]:
        return [
            f"{self.return_lines[line]}:{line}"
            for line in sorted(self.return_lines)
            if line not in self.hit
        ]


def rollouts(task: str, rng: np.random.Generator, episodes: int, steps: int, noise: float):
    env_cls = metaworld.ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{task}-goal-observable"]
    env = env_cls(seed=int(rng.integers(2**31)))
    # Draw resets from the env's own seeded generator, not numpy's global one, so that the
    # fixtures are the same on every run.
    env.seeded_rand_vec = True
    env.seed(int(rng.integers(2**31)))
    policy = POLICIES[task]()
    tracer = BranchTracer(POLICIES[task])
    observations, actions = [], []
    probe_observations, probe_actions = [], []
    # A separate stream, so that probing does not change the rollouts.
    probe_rng = np.random.default_rng(rng.integers(2**63))
    for _ in range(episodes):
        # The goal-observable constructor freezes the random vector after its first reset;
        # unfreeze it so that every episode draws a new goal and object placement.
        env._freeze_rand_vec = False
        obs, _ = env.reset()
        for _ in range(steps):
            assert obs.dtype == np.float64 and obs.shape == (39,), (obs.dtype, obs.shape)
            with tracer:
                action = policy.get_action(obs)
            observations.append(float_bits(obs))
            actions.append(float_bits(action))
            for probe in probes(obs, probe_rng):
                probe_observations.append(float_bits(probe))
                probe_actions.append(float_bits(policy.get_action(probe)))
            noisy = action + rng.normal(0.0, noise, size=action.shape)
            obs, _, terminated, truncated, _ = env.step(np.clip(noisy, -1.0, 1.0))
            if terminated or truncated:
                break
    env.close()
    return {
        "obs": observations,
        "action": actions,
        "probe_obs": probe_observations,
        "probe_action": probe_actions,
        "missed_branches": tracer.missed(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--tasks", default=",".join(POLICIES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--noise", type=float, default=0.1)
    args = parser.parse_args()

    # `move` warns whenever a gain saturates the action; that is expected here.
    warnings.filterwarnings("ignore")
    rng = np.random.default_rng(args.seed)
    fixtures = {}
    for task in args.tasks.split(","):
        start = time.perf_counter()
        fixtures[task] = rollouts(task, rng, args.episodes, args.steps, args.noise)
        fixtures[task]["seconds"] = time.perf_counter() - start
    with open(args.out, "w") as f:
        json.dump({"metaworld": importlib.metadata.version("metaworld"), "tasks": fixtures}, f)


if __name__ == "__main__":
    main()
