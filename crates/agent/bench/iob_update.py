#!/usr/bin/env python3
"""Plain PyTorch baseline for `iob bench learner`: one IOB update (Algorithm 2 lines 13-20)
written the ordinary way (nn.Sequential networks, a Python loop over the K critics,
torch.cat of state and action, torch.optim.Adam), on random data of the same shapes.

Same mathematics as crates/agent: K minibatches for K critics, targets with the min over
the K target critics, SAC actor loss with the min over the K critics, eq. 6 guidance over
n cached sources + the target policy with M samples each, eq. 7 KL (beta = 30), alpha loss.

    python crates/agent/bench/iob_update.py --batch 1280 --hidden 400 --critics 4 \
        --sources 3 --samples 5 --iters 10 --json
"""

import argparse
import copy
import json
import math
import statistics
import time

import torch
import torch.nn as nn

OBS, ACT = 39, 4
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


def mlp(sizes):
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def actor_dist(actor, obs):
    out = actor(obs)
    mean, raw = out[:, :ACT], out[:, ACT:]
    log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(raw) + 1)
    return mean, log_std


def sample(mean, log_std, noise):
    u = mean + log_std.exp() * noise
    log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    log_prob = log_prob - (2 * (math.log(2) - u - nn.functional.softplus(-2 * u))).sum(-1)
    return torch.tanh(u), log_prob


def q_min(critics, obs, act):
    return torch.stack([c(torch.cat([obs, act], -1)).squeeze(-1) for c in critics]).min(0).values


def kl(pm, pls, qm, qls):
    return (qls - pls + ((2 * pls).exp() + (pm - qm).pow(2)) / (2 * (2 * qls).exp()) - 0.5).sum(-1)


class Learner:
    """The IOB learner of crates/agent written plainly: `update(batch)` is Algorithm 2 lines
    13-19, with `batch(n)` drawing n transitions (dict of tensors, sources' Gaussians cached)."""

    def __init__(self, hidden, layers=3, critics=4, samples=5, beta=30.0, lr=3e-4,
                 init_alpha=1.0, alpha_lr=None):
        self.K, self.M, self.beta = critics, samples, beta
        self.gamma, self.tau = 0.99, 0.005
        self.target_entropy = -float(ACT)
        self.actor = mlp([OBS] + [hidden] * layers + [2 * ACT])
        self.critics = [mlp([OBS + ACT] + [hidden] * layers + [1]) for _ in range(critics)]
        self.targets = [copy.deepcopy(c) for c in self.critics]
        for t in self.targets:
            t.requires_grad_(False)
        self.log_alpha = torch.full((1,), math.log(init_alpha), requires_grad=True)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=lr)
        self.critic_opts = [torch.optim.Adam(c.parameters(), lr=lr) for c in self.critics]
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=alpha_lr or lr)

    def guidance(self, obs, mean, log_std, src_mean, src_log_std, alpha):
        """eq. 6: the mean and log-std of the best candidate per state ([B, A] each), from
        the sources' Gaussians ([B, N, A]) and the target policy's, M samples each."""
        with torch.no_grad():
            cm = torch.cat([src_mean.transpose(0, 1), mean.detach().unsqueeze(0)], 0)  # [C, B, A]
            cls = torch.cat([src_log_std.transpose(0, 1), log_std.detach().unsqueeze(0)], 0)
            C, B = cm.shape[0], cm.shape[1]
            noise = torch.randn(C, self.M, B, ACT)
            ga, glp = sample(cm.unsqueeze(1), cls.unsqueeze(1), noise)  # [C, M, B, A], [C, M, B]
            obs_rep = obs.expand(C, self.M, B, OBS)
            score = (q_min(self.critics, obs_rep, ga) - alpha * glp).mean(1)  # [C, B]
            choice = score.argmax(0)
            return cm[choice, torch.arange(B)], cls[choice, torch.arange(B)]

    def update(self, batch, B):
        alpha = self.log_alpha.exp().item()
        # Line 13: K minibatches, critic k on its own.
        for k in range(self.K):
            b = batch(B)
            with torch.no_grad():
                m, ls = actor_dist(self.actor, b["next_obs"])
                a2, lp2 = sample(m, ls, torch.randn_like(m))
                v = q_min(self.targets, b["next_obs"], a2) - alpha * lp2
                y = b["rew"] + self.gamma * (1 - b["term"]) * v
            q = self.critics[k](torch.cat([b["obs"], b["act"]], -1)).squeeze(-1)
            loss = (q - y).pow(2).mean()
            self.critic_opts[k].zero_grad()
            loss.backward()
            self.critic_opts[k].step()
        # Line 14.
        with torch.no_grad():
            for c, t in zip(self.critics, self.targets):
                for pc, pt in zip(c.parameters(), t.parameters()):
                    pt.mul_(1 - self.tau).add_(self.tau * pc)
        # Lines 15-18.
        b = batch(B)
        m, ls = actor_dist(self.actor, b["obs"])
        act, lp = sample(m, ls, torch.randn_like(m))
        for c in self.critics:
            c.requires_grad_(False)
        sac = (alpha * lp - q_min(self.critics, b["obs"], act)).mean()
        gm, gls = self.guidance(b["obs"], m, ls, b["src_mean"], b["src_log_std"], alpha)
        for c in self.critics:
            c.requires_grad_(True)
        loss = sac + self.beta * kl(m, ls, gm, gls).mean()
        self.actor_opt.zero_grad()
        loss.backward()
        self.actor_opt.step()
        # Line 19.
        alpha_loss = (self.log_alpha.exp() * (-lp.detach() - self.target_entropy)).mean()
        self.alpha_opt.zero_grad()
        alpha_loss.backward()
        self.alpha_opt.step()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--batch", type=int, default=1280)
    p.add_argument("--hidden", type=int, default=400)
    p.add_argument("--critics", type=int, default=4)
    p.add_argument("--sources", type=int, default=3)
    p.add_argument("--samples", type=int, default=5)
    p.add_argument("--iters", type=int, default=10)
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    B, K, N, M, H = a.batch, a.critics, a.sources, a.samples, a.hidden
    learner = Learner(H, critics=K, samples=M)

    size = 4 * B * K
    buf = dict(
        obs=torch.rand(size, OBS) * 2 - 1,
        act=torch.rand(size, ACT) * 2 - 1,
        rew=-torch.rand(size),
        next_obs=torch.rand(size, OBS) * 2 - 1,
        term=torch.zeros(size),
        src_mean=torch.rand(size, N, ACT) * 2 - 1,
        src_log_std=torch.rand(size, N, ACT) * 2 - 2,
    )

    def batch(n):
        idx = torch.randint(0, size, (n,))
        return {k: v[idx] for k, v in buf.items()}

    def update():
        learner.update(batch, B)

    for _ in range(2):
        update()
    times = []
    for _ in range(a.iters):
        t0 = time.perf_counter()
        update()
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    report = dict(
        impl="pytorch",
        updates_per_sec=1.0 / med,
        median_ms=med * 1e3,
        min_ms=min(times) * 1e3,
        max_ms=max(times) * 1e3,
        batch=B,
        hidden=H,
        critics=K,
        sources=N,
        samples=M,
        iters=a.iters,
        threads=torch.get_num_threads(),
        torch=torch.__version__,
    )
    print(json.dumps(report) if a.json else report)


if __name__ == "__main__":
    main()
