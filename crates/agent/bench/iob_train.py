#!/usr/bin/env python3
"""Plain PyTorch end-to-end baseline for `iob train`: IOB on Python Meta-World 3.1.1 in one
process, the learner of iob_update.py (same mathematics as crates/agent) fed by the usual
loop: uniform random actions for the first --random-steps, then Behavior-π (with probability
ε the eq. 6 guidance policy of the current state, else the target policy), one update per
env step from there on. The sources are Meta-World's scripted policies as
N(atanh(clip(a, ±0.9)), σ), their Gaussians cached in replay as `iob train` does. No
evaluations and no checkpoints: only the training loop is timed, so compare it with an
`iob train` whose eval_every and checkpoint_every are past its budget
(configs/bench-e2e-hammer.toml).

    $VENV/bin/python crates/agent/bench/iob_train.py --task hammer-v3 --steps 6000 --json
"""

import argparse
import json
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
CLIP = 0.9


def make_env(task, seed):
    import numpy as np
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    env = ALL_V3_ENVIRONMENTS[task]()
    env._partially_observable = False
    del env.sawyer_observation_space
    env._set_task_called = True
    env._freeze_rand_vec = False
    np.random.seed(seed)
    return env


def scripted(task):
    import metaworld.policies as policies

    name = "Sawyer" + "".join(w.capitalize() for w in task.replace("-v3", "").split("-")) + "V3Policy"
    return getattr(policies, name)()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="hammer-v3")
    p.add_argument("--sources", nargs="*", default=["reach-v3", "push-v3", "pick-place-v3"])
    p.add_argument("--sigma", type=float, default=0.5)
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--random-steps", type=int, default=2000, help="guidance starts after them")
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--layers", type=int, default=2)
    p.add_argument("--critics", type=int, default=4)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--samples", type=int, default=5)
    p.add_argument("--epsilon", type=float, default=0.2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    sys.path.insert(0, HERE)
    sys.path.insert(0, os.path.join(HERE, "..", "..", "..", "tests", "parity"))
    import warnings

    warnings.filterwarnings("ignore")
    from iob_update import ACT, OBS, Learner, actor_dist, sample
    from parity import patch_reset_mocap_welds

    patch_reset_mocap_welds()
    env = make_env(a.task, a.seed)
    sources = [scripted(t) for t in a.sources]
    N = len(sources)
    learner = Learner(a.hidden, layers=a.layers, critics=a.critics, samples=a.samples)
    rng = np.random.default_rng(a.seed)

    cap = a.steps
    buf = dict(
        obs=torch.zeros(cap, OBS), act=torch.zeros(cap, ACT), rew=torch.zeros(cap),
        next_obs=torch.zeros(cap, OBS), term=torch.zeros(cap),
        src_mean=torch.zeros(cap, N, ACT),
        src_log_std=torch.full((cap, N, ACT), math.log(a.sigma)),
    )
    size = 0

    def batch(n):
        idx = torch.randint(0, size, (n,))
        return {k: v[idx] for k, v in buf.items()}

    def source_means(obs):
        acts = np.stack([np.clip(s.get_action(obs), -CLIP, CLIP) for s in sources])
        return torch.from_numpy(np.arctanh(acts)).float()

    start = time.perf_counter()
    obs, _ = env.reset()
    t_ep, guided, updates = 0, 0, 0
    for t in range(a.steps):
        o = torch.from_numpy(obs).float()
        means = source_means(obs)
        if t < a.random_steps:
            action = rng.uniform(-1.0, 1.0, ACT)
        else:
            with torch.no_grad():
                m, ls = actor_dist(learner.actor, o.unsqueeze(0))
                if rng.random() < a.epsilon:
                    guided += 1
                    alpha = learner.log_alpha.exp().item()
                    m, ls = learner.guidance(o.unsqueeze(0), m, ls, means.unsqueeze(0),
                                             buf["src_log_std"][0].unsqueeze(0), alpha)
                action, _ = sample(m, ls, torch.randn_like(m))
                action = action.squeeze(0).numpy()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        t_ep += 1
        buf["obs"][size] = o
        buf["act"][size] = torch.from_numpy(np.asarray(action)).float()
        buf["rew"][size] = float(reward)
        buf["next_obs"][size] = torch.from_numpy(next_obs).float()
        buf["term"][size] = float(terminated)
        buf["src_mean"][size] = means
        size += 1
        obs = next_obs
        if terminated or truncated or t_ep >= env.max_path_length:
            obs, _ = env.reset()
            t_ep = 0
        if t >= a.random_steps:
            learner.update(batch, a.batch)
            updates += 1
    wall = time.perf_counter() - start
    report = dict(impl="pytorch", task=a.task, env_steps=a.steps, updates=updates,
                  guided_steps=guided, wall_seconds=wall, env_steps_per_sec=a.steps / wall,
                  hidden=a.hidden, layers=a.layers, critics=a.critics, batch=a.batch,
                  samples=a.samples, threads=torch.get_num_threads(), torch=torch.__version__)
    print(json.dumps(report) if a.json else report)


if __name__ == "__main__":
    # One core unless asked: the BLAS pools read these when numpy is first imported.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    main()
