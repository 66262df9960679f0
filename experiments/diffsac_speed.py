"""What does DiffSAC's diffusion actor cost against its Gaussian switch, per action and per update?

    nice -n 10 python experiments/diffsac_speed.py                       # Hopper-v5 sizes, CPU, 1 thread
    python experiments/diffsac_speed.py --device cuda --threads 0        # on a GPU

Times exactly the work of agents/diffsac.py: one action (batch 1, no grad), and one full SAC update
on a batch (critic target through the chain at s', critic step, actor step through the chain with
its gradient clip, temperature step); the median over repeats, after a warm-up. Observation and
action sizes default to Hopper-v5's (11, 3); the widths to the agent's defaults.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import torch.nn.functional as F

from agents import diffsac


def update(actor, qf1, qf2, qf1_t, qf2_t, q_opt, a_opt_actor, log_alpha, a_opt, batch, policy: str, clip: float):
    """One critic + actor + temperature update as in agents/diffsac.py (policy_frequency 1)."""
    obs, act, rew, next_obs, term = batch
    alpha = log_alpha.exp().item()
    with torch.no_grad():
        next_a, next_logp = actor.get_action(next_obs)
        target = rew + 0.99 * (1 - term) * (torch.min(qf1_t(next_obs, next_a), qf2_t(next_obs, next_a)) - alpha * next_logp).view(-1)
    q_loss = F.mse_loss(qf1(obs, act).view(-1), target) + F.mse_loss(qf2(obs, act).view(-1), target)
    q_opt.zero_grad()
    q_loss.backward()
    q_opt.step()
    pi, logp = actor.get_action(obs)
    actor_loss = (alpha * logp - torch.min(qf1(obs, pi), qf2(obs, pi))).mean()
    a_opt_actor.zero_grad()
    actor_loss.backward()
    if policy == "diffusion":
        torch.nn.utils.clip_grad_norm_(actor.parameters(), clip)
    a_opt_actor.step()
    alpha_loss = (-log_alpha.exp() * (logp.detach() - act.shape[1])).mean()
    a_opt.zero_grad()
    alpha_loss.backward()
    a_opt.step()
    with torch.no_grad():
        for net, tgt in ((qf1, qf1_t), (qf2, qf2_t)):
            for p, tp in zip(net.parameters(), tgt.parameters()):
                tp.mul_(0.995).add_(0.005 * p)


def median_time(fn, repeats: int, warmup: int, device) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--obs-dim", type=int, default=11)
    p.add_argument("--action-dim", type=int, default=3)
    p.add_argument("--hidden-dim", type=int, default=256)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--steps", type=int, nargs="+", default=[5], help="diffusion K values to time")
    p.add_argument("--repeats", type=int, default=200)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (0: torch's default)")
    a = p.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    device = torch.device(a.device)
    torch.manual_seed(0)
    S, A, B = a.obs_dim, a.action_dim, a.batch_size
    scale, bias = np.ones(A, np.float32), np.zeros(A, np.float32)
    batch = (torch.randn(B, S, device=device), torch.rand(B, A, device=device) * 2 - 1, torch.randn(B, device=device),
             torch.randn(B, S, device=device), torch.zeros(B, device=device))  # fmt: skip
    configs = [("gaussian", None)] + [("diffusion", k) for k in a.steps]
    print(f"device {device} ({torch.get_num_threads()} threads), obs {S}, action {A}, hidden {a.hidden_dim}, batch {B}")
    print(f"| policy | K | actor params | action (ms, batch 1) | update (ms, batch {B}) | updates/s |")
    print("|---|---|---|---|---|---|")
    for policy, K in configs:
        if policy == "gaussian":
            actor = diffsac.GaussianActor(S, A, scale, bias, a.hidden_dim).to(device)
        else:
            actor = diffsac.DiffusionActor(S, A, scale, bias, K, a.hidden_dim).to(device)
        qf1, qf2, qf1_t, qf2_t = (diffsac.SoftQNetwork(S, A, a.hidden_dim).to(device) for _ in range(4))
        q_opt = torch.optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=1e-3)
        actor_opt = torch.optim.Adam(actor.parameters(), lr=3e-4)
        log_alpha = torch.zeros(1, requires_grad=True, device=device)
        a_opt = torch.optim.Adam([log_alpha], lr=1e-3)
        one = torch.randn(1, S, device=device)
        nets = (actor, qf1, qf2, qf1_t, qf2_t, q_opt, actor_opt, log_alpha, a_opt)

        def act(actor=actor, one=one):
            with torch.no_grad():
                actor.get_action(one)

        def step(nets=nets, policy=policy):
            update(*nets, batch, policy, 1.0)

        act_s = median_time(act, a.repeats, 20, device)
        upd_s = median_time(step, max(20, a.repeats // 4), 5, device)
        n = sum(p.numel() for p in actor.parameters())
        print(f"| {policy} | {K or '-'} | {n} | {act_s * 1e3:.3f} | {upd_s * 1e3:.2f} | {1 / upd_s:.0f} |")


if __name__ == "__main__":
    main()
