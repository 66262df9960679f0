# DiffSAC, the soft actor-critic with a diffusion policy of Diff-HySAC (Le et al., RA-L 2025,
# section 2.1), on ordinary continuous-control Gymnasium tasks (state vector in, action vector out).
# A single-file reference in the style of CleanRL's sac_continuous_action.py; `--policy gaussian`
# is CleanRL's SAC itself, so that the diffusion max-entropy machinery is checked against an agent
# with published reference returns (CleanRL: SAC Hopper 2310 +- 343 at 1M steps).
"""DiffSAC: SAC whose actor is a K-step denoising chain with a learned, state-conditioned std.

The policy pi_theta(a | s) is a reverse diffusion chain a^K -> a^(K-1) -> ... -> a^0 in pre-tanh
action space, conditioned on the state; every step is a reparameterised Gaussian
p_theta(a^(k-1) | a^k, k, s) = N(mu_theta(a^k, k, s), sigma_theta(a^k, k, s)^2), and the executed
action is tanh(a^0), rescaled to the action box. The entropy term of the paper's objective is the
log-likelihood of the whole sampled path (paper section 2.1), here divided by K (a per-step average)
so that CleanRL's target entropy -|A| keeps its meaning. Run ``python agents/diffsac.py --help``.

Why the std is learned: with a FIXED per-step std (the DDPM posterior std) and reparameterised
sampling a^(k-1) = mu + sigma z, each step's log-density at the sample is -z^2/2 - log sigma - const:
it does not depend on the weights, so the entropy term gives the actor no gradient at all and an
auto-tuned temperature drifts (tests/test_agents_diffsac.py shows both gradients).
"""

from __future__ import annotations

import math
import os
import random
import time
from dataclasses import dataclass
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro

os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # deterministic cuBLAS (read at its first call)


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True` and deterministic algorithms"""
    cuda: bool = True
    """if toggled, cuda will be enabled when available"""
    track: bool = False
    """if toggled, this experiment will be tracked with Weights and Biases"""
    wandb_project_name: str = "nonprehensile-gym"
    """the wandb's project name"""
    wandb_entity: str | None = None
    """the entity (team) of wandb's project"""
    capture_video: bool = False
    """whether to capture videos of the agent performances (check out `videos` folder)"""

    # Algorithm specific arguments
    env_id: str = "Hopper-v5"
    """the id of the environment"""
    total_timesteps: int = 1_000_000
    """total env steps of the experiment (all envs together)"""
    num_envs: int = 1
    """the number of parallel game environments"""
    buffer_size: int = 1_000_000
    """the replay memory buffer size, transitions"""
    gamma: float = 0.99
    """the discount factor gamma"""
    tau: float = 0.005
    """target smoothing coefficient"""
    batch_size: int = 256
    """the batch size of sample from the replay memory"""
    learning_starts: int = 5_000
    """env steps of uniformly random actions before learning starts"""
    policy_lr: float = 3e-4
    """the learning rate of the policy network optimizer"""
    q_lr: float = 1e-3
    """the learning rate of the Q network optimizer (and of the temperature)"""
    policy_frequency: int = 2
    """the frequency of training the policy (delayed; that many actor updates then, as CleanRL)"""
    target_network_frequency: int = 1
    """the frequency of updates for the target networks"""
    alpha: float = 0.2
    """entropy regularization coefficient (used when autotune is off)"""
    autotune: bool = True
    """automatic tuning of the entropy coefficient to the target entropy -|A|"""
    policy: Literal["gaussian", "diffusion"] = "diffusion"
    """actor: diffusion (DiffSAC's K-step denoising chain) or gaussian (CleanRL's tanh-Gaussian SAC)"""
    diffusion_steps: int = 5
    """K, the number of denoising steps of the diffusion policy"""
    min_std: float = 0.05
    """floor of every denoising step's std (every std in a log-prob); < 0.089 keeps the target -|A| reachable"""
    hidden_dim: int = 256
    """width of the critics (2 ReLU layers), the Gaussian actor (2 ReLU) and the noise predictor (3 Mish)"""
    actor_grad_clip: float = 1.0
    """max gradient norm of the diffusion actor (Diffusion-QL); the Gaussian actor is not clipped (CleanRL)"""
    eval_every: int = 10_000
    """evaluate the deterministic policy every this many env steps (0: only at the end)"""
    eval_episodes: int = 10
    """episodes per evaluation (fixed seeds 100000, 100001, ...)"""
    save_model: bool = True
    """save the final model into `runs/{run_name}/{exp_name}.cleanrl_model` (--no-save-model: do not)"""
    checkpoint_every: int = 0
    """write a resumable checkpoint `runs/{run_name}/checkpoint.pt` every this many env steps (0: never)"""
    resume: str | None = None
    """path of a checkpoint to continue a killed run from (same losses as the uninterrupted run)"""
    load_model: str | None = None
    """path of a saved model (or checkpoint) to load the networks from (its policy architecture is used)"""
    eval_only: bool = False
    """with --load-model: only evaluate and print the mean +- std return"""
    log_every: int = 100
    """write losses and charts to TensorBoard every this many env steps"""
    torch_threads: int = 0
    """torch CPU threads (0: torch's default; 1 is faster on a busy machine)"""


ARCHITECTURE = ("policy", "diffusion_steps", "min_std", "hidden_dim")  # what a saved model fixes


def floor_entropy_per_dim(min_std: float) -> float:
    """The lowest entropy a denoising step can have, per action dimension: its std at the floor,
    E[-log N(a; mu, min_std^2)] = log(2 pi e) / 2 + log min_std. The per-step estimate adds
    E[log |d a / d a^0|] / K <= sum(log action_scale) / K (lower only where the tanh saturates). The
    target -|A| must lie above that, or the auto-tuned temperature only ever falls (to 0): DPPO's floor
    0.1 gives -0.88 > -1 per dimension (measured: InvertedPendulum-v5 pinned every step's std at 0.10,
    estimate -0.65 = -0.88 + log(3) / 5), hence the default 0.05 (-1.58), within the literature's 0.05-0.1."""
    return 0.5 * math.log(2 * math.pi * math.e) + math.log(min_std)


# ----------------------------------------------------------------------------------- environment
def make_env(env_id: str, seed: int, idx: int, capture_video: bool, run_name: str):
    def thunk():
        if capture_video and idx == 0:
            env = gym.make(env_id, render_mode="rgb_array")
            env = gym.wrappers.RecordVideo(env, f"videos/{run_name}")
        else:
            env = gym.make(env_id)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env.action_space.seed(seed)
        return env

    return thunk


def make_vector_env(args: Args, run_name: str) -> gym.vector.VectorEnv:
    """gymnasium 1.x autoresets in NEXT_STEP mode: the step that reports a done returns the true
    final observation, the step after it returns the reset observation with reward 0, and the
    training loop skips that one transition per sub-env (CleanRL targets gymnasium 0.29, where
    the reset happened within the done step)."""
    fns = [make_env(args.env_id, args.seed + i, i, args.capture_video, run_name) for i in range(args.num_envs)]
    envs = gym.vector.SyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    assert isinstance(envs.single_action_space, gym.spaces.Box), "only continuous action space is supported"
    return envs


# ----------------------------------------------------------------------------------- critic
class SoftQNetwork(nn.Module):
    """CleanRL's soft Q network: Q(s, a) = MLP([s, a]), obs (B, O), action (B, A) env units -> (B, 1)."""

    def __init__(self, obs_dim: int, action_dim: int, hidden_dim: int = 256):
        super().__init__()
        self.fc1 = nn.Linear(obs_dim + action_dim, hidden_dim)
        self.fc2 = nn.Linear(hidden_dim, hidden_dim)
        self.fc3 = nn.Linear(hidden_dim, 1)

    def forward(self, x, a):
        x = torch.cat([x, a], 1)
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        return self.fc3(x)


def tanh_log_det(u: torch.Tensor, action_scale: torch.Tensor) -> torch.Tensor:
    """log |d a / d u| of a = scale * tanh(u) + bias, summed over the action axes: u (B, A) -> (B,).
    CleanRL's log(scale (1 - tanh(u)^2) + 1e-6); the 1e-6 keeps a saturated tanh finite. The final
    action is squashed, never clamped: a clamp has no density to correct for."""
    return torch.log(action_scale * (1 - torch.tanh(u).pow(2)) + 1e-6).sum(-1)


# ----------------------------------------------------------------------------------- Gaussian actor (CleanRL's)
LOG_STD_MAX, LOG_STD_MIN = 2, -5


class GaussianActor(nn.Module):
    """CleanRL's tanh-Gaussian actor: mean and log-std (soft-bounded to [-5, 2]) of u, a = tanh(u)."""

    def __init__(self, obs_dim: int, action_dim: int, action_scale, action_bias, hidden_dim: int = 256):
        super().__init__()
        self.fc1 = nn.Linear(obs_dim, hidden_dim)
        self.fc2 = nn.Linear(hidden_dim, hidden_dim)
        self.fc_mean = nn.Linear(hidden_dim, action_dim)
        self.fc_logstd = nn.Linear(hidden_dim, action_dim)
        # action rescaling
        self.register_buffer("action_scale", torch.as_tensor(action_scale, dtype=torch.float32))
        self.register_buffer("action_bias", torch.as_tensor(action_bias, dtype=torch.float32))

    def forward(self, x):
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        mean = self.fc_mean(x)
        log_std = torch.tanh(self.fc_logstd(x))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)  # From SpinUp / Denis Yarats
        return mean, log_std

    def get_action(self, x):
        """Reparameterised a ~ pi(. | s): obs (B, O) -> action (B, A) env units, log pi(a | s) (B, 1)."""
        mean, log_std = self(x)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)  # for reparameterization trick (mean + std * N(0,1))
        log_prob = (-0.5 * ((u - mean) / std).pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - tanh_log_det(u, self.action_scale)  # Enforcing Action Bound
        return torch.tanh(u) * self.action_scale + self.action_bias, log_prob[:, None]

    def deterministic_action(self, x):
        return torch.tanh(self(x)[0]) * self.action_scale + self.action_bias


# ----------------------------------------------------------------------------------- diffusion actor
VP_BETA_MIN, VP_BETA_MAX = 0.1, 10.0
X0_CLIP = 3.0  # pre-tanh units: tanh(3) = 0.995 (a [-1, 1] clip here would cap |a| at tanh(1) = 0.76)
DIFF_LOG_STD_MAX = 0.0  # a denoising step is never noisier than the N(0, I) prior


def vp_schedule(K: int, beta_min: float = VP_BETA_MIN, beta_max: float = VP_BETA_MAX) -> dict[str, torch.Tensor]:
    """The discretised variance-preserving SDE schedule (Song et al. 2021; Diffusion-QL's
    vp_beta_schedule) for K steps, every tensor (K,) indexed k-1 for step k = 1..K:
      alpha_k = exp(-beta_min / K - (beta_max - beta_min) (2k - 1) / (2 K^2)),   beta_k = 1 - alpha_k,
      alpha_bar_k = prod_{j<=k} alpha_j = exp(-beta_min k / K - (beta_max - beta_min) k^2 / (2 K^2)),
    so alpha_bar_K = exp(-(beta_min + beta_max) / 2) = 0.0064 whatever K: a^K is noise for any K
    (the linear DDPM 1e-4..2e-2 schedule leaves alpha_bar_5 = 0.95: the chain would barely denoise).
    Also the DDPM posterior q(a^(k-1) | a^k, a^0) coefficients (Ho et al. 2020, Eq. 7):
      mean = coef_x0_k a^0 + coef_xk_k a^k, variance = beta_k (1 - alpha_bar_(k-1)) / (1 - alpha_bar_k)."""
    k = torch.arange(1, K + 1, dtype=torch.float64)
    alphas = torch.exp(-beta_min / K - 0.5 * (beta_max - beta_min) * (2 * k - 1) / K**2)
    betas = 1 - alphas
    alpha_bars = torch.cumprod(alphas, 0)
    alpha_bars_prev = torch.cat([torch.ones(1, dtype=torch.float64), alpha_bars[:-1]])
    sched = dict(
        betas=betas, alphas=alphas, alpha_bars=alpha_bars, alpha_bars_prev=alpha_bars_prev,
        coef_x0=betas * alpha_bars_prev.sqrt() / (1 - alpha_bars),
        coef_xk=(1 - alpha_bars_prev) * alphas.sqrt() / (1 - alpha_bars),
        posterior_var=betas * (1 - alpha_bars_prev) / (1 - alpha_bars),
    )  # fmt: skip
    return {name: t.float() for name, t in sched.items()}


class SinusoidalPosEmb(nn.Module):
    """Transformer-style embedding of the step index: k (B,) -> (B, dim) = [sin(k w_i), cos(k w_i)]."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, k):
        half = self.dim // 2
        w = torch.exp(torch.arange(half, device=k.device) * -(math.log(10000) / (half - 1)))
        x = k[:, None] * w[None]
        return torch.cat([x.sin(), x.cos()], -1)


class DiffusionActor(nn.Module):
    """The diffusion policy: a K-step reverse chain in pre-tanh space, conditioned on the state.

    Noise predictor as Diffusion-QL (Wang et al. 2023): step embedding 16 -> 32 -> 16 (sinusoidal,
    Mish), then [a^k, emb(k), s] -> 3 x hidden Mish -> two heads: eps_theta (the noise in a^k) and
    the raw log-std of the step. Each step k = K..1 (paper section 2.1, the reparameterisation
    a^(k-1) = f_theta(eps; a^k, k, s)):
      a0_hat = clip((a^k - sqrt(1 - alpha_bar_k) eps_theta) / sqrt(alpha_bar_k), +-X0_CLIP)   (DDPM Eq. 15)
      mu     = coef_x0_k a0_hat + coef_xk_k a^k                                              (DDPM Eq. 7)
      sigma  = exp(log min_std + (DIFF_LOG_STD_MAX - log min_std) sigmoid(raw))  in [min_std, 1]
      a^(k-1) = mu + sigma z,  z ~ N(0, I)
    The std is learned and state-conditioned (so that the chain log-likelihood has a gradient) and
    bounded smoothly: it can never fall below the floor (the last DDPM step has zero posterior
    variance, a log-density without a floor would diverge) and keeps a gradient at the floor's
    neighbourhood (a hard clamp would cut it). learn_std=False gives the fixed-std chain (the
    DDPM posterior std, floored) that the tests use to show why the std must be learned.
    """

    def __init__(self, obs_dim: int, action_dim: int, action_scale, action_bias, K: int = 5,
                 hidden_dim: int = 256, min_std: float = 0.05, learn_std: bool = True):  # fmt: skip
        super().__init__()
        self.K, self.action_dim, self.min_std, self.learn_std = K, action_dim, min_std, learn_std
        self.time_mlp = nn.Sequential(SinusoidalPosEmb(16), nn.Linear(16, 32), nn.Mish(), nn.Linear(32, 16))
        self.mid = nn.Sequential(
            nn.Linear(action_dim + 16 + obs_dim, hidden_dim), nn.Mish(),
            nn.Linear(hidden_dim, hidden_dim), nn.Mish(),
            nn.Linear(hidden_dim, hidden_dim), nn.Mish(),
        )  # fmt: skip
        self.eps_head = nn.Linear(hidden_dim, action_dim)
        self.log_std_head = nn.Linear(hidden_dim, action_dim)
        for name, t in vp_schedule(K).items():
            self.register_buffer(name, t)
        self.register_buffer("action_scale", torch.as_tensor(action_scale, dtype=torch.float32))
        self.register_buffer("action_bias", torch.as_tensor(action_bias, dtype=torch.float32))

    def network(self, x, k: int, obs):
        """eps_theta and the raw (unbounded) log-std: x = a^k (B, A), step k in 1..K, obs (B, O)."""
        emb = self.time_mlp(torch.full((x.shape[0],), float(k), device=x.device))
        h = self.mid(torch.cat([x, emb, obs], -1))
        return self.eps_head(h), self.log_std_head(h)

    def step_distribution(self, x, k: int, obs) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std (B, A) of p_theta(a^(k-1) | a^k = x, k, s); every std is >= min_std."""
        eps, raw_log_std = self.network(x, k, obs)
        i = k - 1
        x0 = (x - (1 - self.alpha_bars[i]).sqrt() * eps) / self.alpha_bars[i].sqrt()  # DDPM Eq. 15
        # Diffusion-QL's clip of x0_hat; at k = 1 it is the last mean, with no gradient past the clip
        x0 = x0.clamp(-X0_CLIP, X0_CLIP)
        mean = self.coef_x0[i] * x0 + self.coef_xk[i] * x  # DDPM Eq. 7, the posterior mean
        if self.learn_std:
            lo = math.log(self.min_std)
            std = torch.exp(lo + (DIFF_LOG_STD_MAX - lo) * torch.sigmoid(raw_log_std))
        else:  # the ablation: the DDPM posterior std (k = 1: zero), floored
            std = self.posterior_var[i].sqrt().clamp_min(self.min_std).expand_as(mean)
        return mean, std

    def sample(self, obs, deterministic: bool = False, trace: bool = False):
        """Run the chain a^K ~ N(0, I) -> a^0, squash a = scale tanh(a^0) + bias.

        obs (B, O) -> action (B, A) env units, chain log-likelihood (B,), trace (dict or None).
        chain log-likelihood = sum_{k=1..K} log N(a^(k-1); mu_k, sigma_k^2) - log |d a / d a^0|,
        the log-density of the sampled path (paper section 2.1, J_pi's entropy term; the prior
        log N(a^K; 0, I) has no parameters and is left out, as in the paper's gradient, k = 1..K).
        Gradients flow through every step (reparameterised). deterministic: a^K = 0 and z = 0 at
        every step (the noise-free path; its log-likelihood is not meaningful). trace: the lists
        x [a^K .. a^0], mean, std, z for the tests."""
        B = obs.shape[0]
        x = torch.zeros(B, self.action_dim, device=obs.device)
        if not deterministic:
            x = torch.randn_like(x)
        log_prob = torch.zeros(B, device=obs.device)
        record = {"x": [x], "mean": [], "std": [], "z": []} if trace else None
        for k in range(self.K, 0, -1):
            mean, std = self.step_distribution(x, k, obs)
            z = torch.zeros_like(mean) if deterministic else torch.randn_like(mean)
            x = mean + std * z  # reparameterised: a^(k-1) = f_theta(z; a^k, k, s)
            # log N(a^(k-1); mu, sigma^2) at the sample, written with z = (a^(k-1) - mu) / sigma, which is
            # exact; this is where a fixed std would leave no dependence on theta
            log_prob = log_prob + (-0.5 * z.pow(2) - std.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
            if trace:
                record["x"].append(x), record["mean"].append(mean), record["std"].append(std), record["z"].append(z)
        log_prob = log_prob - tanh_log_det(x, self.action_scale)  # tanh squashing with its Jacobian
        return torch.tanh(x) * self.action_scale + self.action_bias, log_prob, record

    def get_action(self, x):
        """Reparameterised a ~ pi(. | s): obs (B, O) -> action (B, A), log pi estimate (B, 1) on the
        per-step scale: the chain log-likelihood / K, so that the target entropy -|A| (CleanRL's) is
        meaningful for any K (the sum would need -K |A|; this is the paper's objective with alpha / K)."""
        action, chain_log_prob, _ = self.sample(x)
        return action, (chain_log_prob / self.K)[:, None]

    def deterministic_action(self, x):
        return self.sample(x, deterministic=True)[0]


def make_actor(args: Args, obs_dim: int, action_dim: int, action_scale, action_bias) -> nn.Module:
    if args.policy == "gaussian":
        return GaussianActor(obs_dim, action_dim, action_scale, action_bias, args.hidden_dim)
    return DiffusionActor(obs_dim, action_dim, action_scale, action_bias, args.diffusion_steps, args.hidden_dim,
                          args.min_std)  # fmt: skip


# ----------------------------------------------------------------------------------- replay buffer
class ReplayBuffer:
    """A ring of transitions (obs (O,), next_obs (O,), action (A,), reward, terminated) as float32."""

    def __init__(self, buffer_size: int, obs_dim: int, action_dim: int, device):
        self.size, self.device, self.pos, self.full = buffer_size, device, 0, False
        self.obs = np.zeros((buffer_size, obs_dim), np.float32)
        self.next_obs = np.zeros((buffer_size, obs_dim), np.float32)
        self.actions = np.zeros((buffer_size, action_dim), np.float32)
        self.rewards = np.zeros(buffer_size, np.float32)
        self.terminations = np.zeros(buffer_size, np.float32)

    def __len__(self):
        return self.size if self.full else self.pos

    def add(self, obs, next_obs, action, reward, terminated):
        self.obs[self.pos], self.next_obs[self.pos], self.actions[self.pos] = obs, next_obs, action
        self.rewards[self.pos], self.terminations[self.pos] = reward, float(terminated)
        self.pos = (self.pos + 1) % self.size
        self.full = self.full or self.pos == 0

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict:
        j = rng.integers(0, len(self), batch_size)
        t = lambda a: torch.from_numpy(a[j]).to(self.device)  # noqa: E731
        return dict(observations=t(self.obs), next_observations=t(self.next_obs), actions=t(self.actions),
                    rewards=t(self.rewards), terminations=t(self.terminations))  # fmt: skip

    def state_dict(self) -> dict:
        n = len(self)
        return dict(size=self.size, pos=self.pos, full=self.full,
                    **{k: getattr(self, k)[:n].copy() for k in ("obs", "next_obs", "actions", "rewards", "terminations")})  # fmt: skip

    def load_state_dict(self, state: dict):
        if state.get("size", self.size) != self.size:  # pos and full index a ring of the saved size
            raise ValueError(
                f"--buffer-size: the checkpoint's ring holds {state['size']} transitions, this one {self.size}"
            )
        for k in ("obs", "next_obs", "actions", "rewards", "terminations"):
            getattr(self, k)[: len(state[k])] = state[k]
        self.pos, self.full = state["pos"], state["full"]


def store_transitions(rb: ReplayBuffer, obs, next_obs, actions, rewards, terminations, prev_done):
    """The boundary rule for one vector step. NEXT_STEP autoreset: after a done, sub-env i's next
    step only returns its new first observation (reward 0, the action ignored): that transition
    is skipped. At a done, next_obs[i] is the true final observation; `terminated` is stored so that
    a termination (the pendulum fell, the hopper fell) stops bootstrapping, while a truncation (time
    limit) is stored as not terminated: it bootstraps from Q(s', a')."""
    for i in range(len(obs)):
        if not prev_done[i]:
            rb.add(obs[i], next_obs[i], actions[i], rewards[i], terminations[i])


# ----------------------------------------------------------------------------------- evaluation
@torch.no_grad()
def evaluate(actor, args: Args, device, eval_env: list) -> list[float]:
    """Returns of ``eval_episodes`` episodes of the deterministic policy (Gaussian: tanh(mean);
    diffusion: the noise-free chain), seeds 100000 + episode. Consumes no training randomness.
    eval_env: a one-element cache of the evaluation env (created on first use)."""
    if not eval_env:
        eval_env.append(gym.make(args.env_id))
    env, returns = eval_env[0], []
    actor.eval()
    for ep in range(args.eval_episodes):
        obs, _ = env.reset(seed=100_000 + ep)
        done, ret = False, 0.0
        while not done:
            action = actor.deterministic_action(torch.as_tensor(obs, dtype=torch.float32, device=device)[None])
            obs, reward, terminated, truncated, _ = env.step(action[0].cpu().numpy())
            ret += float(reward)
            done = terminated or truncated
        returns.append(ret)
    actor.train()
    return returns


# ----------------------------------------------------------------------------------- training
def train(args: Args) -> dict:
    """Train (or, with --eval-only, evaluate). Returns {"losses": [...], "eval": [(step, returns)],
    "run_dir": ..., "updates_per_second": ..., "env_steps_per_second": ...}; losses: one dict per
    critic update (the tests compare them between runs)."""
    run_name = f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"
    resume = torch.load(args.resume, map_location="cpu", weights_only=False) if args.resume else None
    if resume is not None:
        run_name = resume["run_name"]  # continue writing into the killed run's folder
        saved = {k: resume["args"][k] for k in (*ARCHITECTURE, "env_id", "buffer_size")}
        if any(getattr(args, k) != v for k, v in saved.items()):  # the checkpoint's networks, task and ring
            print(f"--resume: using the checkpoint's {saved}")
            args = Args(**{**vars(args), **saved})
    model = None
    if args.load_model:  # the saved model fixes the architecture
        model = torch.load(args.load_model, map_location="cpu", weights_only=False)
        saved = {k: model["args"][k] for k in ARCHITECTURE}
        if any(getattr(args, k) != v for k, v in saved.items()):
            print(f"--load-model: using the saved architecture {saved}")
            args = Args(**{**vars(args), **saved})
    run_dir = f"runs/{run_name}"
    if args.track and not args.eval_only:
        import wandb  # noqa: PLC0415

        wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, sync_tensorboard=True,
                   config=vars(args), name=run_name, monitor_gym=True, save_code=True)  # fmt: skip
    from torch.utils.tensorboard import SummaryWriter  # noqa: PLC0415  (slow import)

    writer = None if args.eval_only else SummaryWriter(run_dir)
    if writer is not None:
        writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in vars(args).items()))

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    # warn_only: a CUDA op without a deterministic kernel warns instead of stopping the run (CPU is exact)
    torch.use_deterministic_algorithms(args.torch_deterministic, warn_only=True)
    rng = np.random.default_rng(args.seed)  # warm-up actions and batch sampling (checkpointed)
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    probe = gym.make(args.env_id)
    obs_dim, action_dim = int(np.prod(probe.observation_space.shape)), int(np.prod(probe.action_space.shape))
    low, high = probe.action_space.low.astype(np.float32), probe.action_space.high.astype(np.float32)
    probe.close()
    action_scale, action_bias = (high - low) / 2.0, (high + low) / 2.0
    actor = make_actor(args, obs_dim, action_dim, action_scale, action_bias).to(device)
    qf1 = SoftQNetwork(obs_dim, action_dim, args.hidden_dim).to(device)
    qf2 = SoftQNetwork(obs_dim, action_dim, args.hidden_dim).to(device)
    if model is not None:
        actor.load_state_dict(model["actor"]), qf1.load_state_dict(model["qf1"]), qf2.load_state_dict(model["qf2"])
    qf1_target = SoftQNetwork(obs_dim, action_dim, args.hidden_dim).to(device)
    qf2_target = SoftQNetwork(obs_dim, action_dim, args.hidden_dim).to(device)
    qf1_target.load_state_dict(qf1.state_dict())
    qf2_target.load_state_dict(qf2.state_dict())
    q_optimizer = torch.optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=args.q_lr)
    actor_optimizer = torch.optim.Adam(list(actor.parameters()), lr=args.policy_lr)

    # Automatic entropy tuning (CleanRL): target -|A|, on the per-step scale for the diffusion chain
    target_entropy = -float(action_dim)
    log_alpha = torch.zeros(1, requires_grad=True, device=device)
    a_optimizer = torch.optim.Adam([log_alpha], lr=args.q_lr)
    alpha = log_alpha.exp().item() if args.autotune else args.alpha
    lowest = floor_entropy_per_dim(args.min_std) * action_dim + float(np.log(action_scale).sum()) / args.diffusion_steps
    if args.policy == "diffusion" and args.autotune and lowest > target_entropy:
        print(f"warning: with --min-std {args.min_std} the per-step entropy estimate stays above {lowest:.2f} > target "
              f"{target_entropy:.0f} unless the tanh saturates: alpha will keep falling")  # fmt: skip
    print(f"{args.exp_name}: {args.policy} policy" + (f" (K = {args.diffusion_steps})" if args.policy == "diffusion" else "")
          + f", {sum(p.numel() for p in actor.parameters())} actor parameters, device {device}")  # fmt: skip

    eval_env: list = []
    if args.eval_only:
        returns = evaluate(actor, args, device, eval_env)
        print(f"{os.path.basename(args.load_model or 'untrained')}: {args.env_id} return "
              f"{np.mean(returns):.1f} +- {np.std(returns):.1f} over {len(returns)} episodes")  # fmt: skip
        eval_env[0].close()
        return {"losses": [], "eval": [(0, returns)], "run_dir": run_dir}

    envs = make_vector_env(args, run_name)
    rb = ReplayBuffer(args.buffer_size, obs_dim, action_dim, device)

    global_step, num_updates = 0, 0
    if resume is not None:
        actor.load_state_dict(resume["actor"]), actor_optimizer.load_state_dict(resume["actor_optimizer"])
        for net, key in ((qf1, "qf1"), (qf2, "qf2"), (qf1_target, "qf1_target"), (qf2_target, "qf2_target")):
            net.load_state_dict(resume[key])
        q_optimizer.load_state_dict(resume["q_optimizer"])
        with torch.no_grad():
            log_alpha.copy_(resume["log_alpha"])
        a_optimizer.load_state_dict(resume["a_optimizer"])
        alpha = log_alpha.exp().item() if args.autotune else args.alpha
        rb.load_state_dict(resume["buffer"])
        global_step, num_updates = resume["global_step"], resume["num_updates"]
        rng.bit_generator.state = resume["numpy_rng"]
        torch.set_rng_state(resume["torch_rng"])
        if resume.get("cuda_rng") is not None and device.type == "cuda":
            torch.cuda.set_rng_state(resume["cuda_rng"], device)
        print(f"resumed {args.resume} at env step {global_step}, update {num_updates}")

    def reset_envs(step: int):
        """Reset every env with a seed derived from (seed, step): the start and every checkpoint are
        episode boundaries, so that a resumed run sees the same episodes as the uninterrupted one."""
        seed = int(np.random.SeedSequence([args.seed, step]).generate_state(1)[0] % 2**31)
        return envs.reset(seed=seed)[0]

    # TRY NOT TO MODIFY: start the game
    obs = reset_envs(global_step)
    prev_done = np.zeros(args.num_envs, bool)
    losses, eval_history = [], []
    start_time, start_step, update_time, updates_timed = time.time(), global_step, 0.0, 0
    progress = _progress(args.total_timesteps, global_step)
    while global_step < args.total_timesteps:
        # ALGO LOGIC: put action logic here
        if global_step < args.learning_starts:
            actions = rng.uniform(low, high, (args.num_envs, action_dim)).astype(np.float32)
        else:
            with torch.no_grad():
                actions, _ = actor.get_action(torch.as_tensor(obs, dtype=torch.float32, device=device))
            actions = actions.cpu().numpy()

        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        global_step += args.num_envs
        progress.update(args.num_envs)
        if "episode" in infos:
            for i in np.flatnonzero(infos["_episode"]):
                writer.add_scalar("charts/episodic_return", infos["episode"]["r"][i], global_step)
                writer.add_scalar("charts/episodic_length", infos["episode"]["l"][i], global_step)
                progress.set_postfix(ret=f"{infos['episode']['r'][i]:.1f}", refresh=False)

        # TRY NOT TO MODIFY: save data to the replay buffer (skipping the NEXT_STEP reset transitions)
        store_transitions(rb, obs, next_obs, actions, rewards, terminations, prev_done)
        prev_done = terminations | truncations
        obs = next_obs

        # ALGO LOGIC: training.
        if global_step > args.learning_starts and len(rb) >= args.batch_size:
            t0 = time.perf_counter()
            data = rb.sample(args.batch_size, rng)
            with torch.no_grad():
                # soft target (paper section 2.1 with CleanRL's critic): a' ~ pi(. | s') through the whole
                # chain, y = r + gamma (1 - terminated) [min_j Q_j'(s', a') - alpha log pi(a' | s')], with
                # log pi the same estimator as the actor's (the chain log-likelihood / K for the diffusion)
                next_state_actions, next_state_log_pi = actor.get_action(data["next_observations"])
                qf1_next_target = qf1_target(data["next_observations"], next_state_actions)
                qf2_next_target = qf2_target(data["next_observations"], next_state_actions)
                min_qf_next_target = torch.min(qf1_next_target, qf2_next_target) - alpha * next_state_log_pi
                next_q_value = data["rewards"] + (1 - data["terminations"]) * args.gamma * min_qf_next_target.view(-1)

            qf1_a_values = qf1(data["observations"], data["actions"]).view(-1)
            qf2_a_values = qf2(data["observations"], data["actions"]).view(-1)
            qf1_loss = F.mse_loss(qf1_a_values, next_q_value)
            qf2_loss = F.mse_loss(qf2_a_values, next_q_value)
            qf_loss = qf1_loss + qf2_loss

            # optimize the model
            q_optimizer.zero_grad()
            qf_loss.backward()
            q_optimizer.step()
            num_updates += 1
            record = {"update": num_updates, "global_step": global_step, "qf_loss": qf_loss.item(),
                      "qf1_loss": qf1_loss.item(), "qf2_loss": qf2_loss.item(),
                      "qf1_values": qf1_a_values.mean().item(), "qf2_values": qf2_a_values.mean().item()}  # fmt: skip

            if global_step % args.policy_frequency == 0:  # TD 3 Delayed update support
                for _ in range(args.policy_frequency):  # compensate for the delay by doing 'actor_update_interval' instead of 1
                    # actor loss (paper section 2.1, J_pi and its gradient): E_s[alpha log pi(a | s) - min_j Q_j(s, a)],
                    # a reparameterised through every denoising step, so the gradient is the paper's
                    # -dQ/da^0 da^0/dtheta + sum_k d log p_theta(a^(k-1) | a^k, k, s) / dtheta (through the learned std)
                    pi, log_pi = actor.get_action(data["observations"])
                    qf1_pi = qf1(data["observations"], pi)
                    qf2_pi = qf2(data["observations"], pi)
                    min_qf_pi = torch.min(qf1_pi, qf2_pi)
                    actor_loss = ((alpha * log_pi) - min_qf_pi).mean()

                    actor_optimizer.zero_grad()
                    actor_loss.backward()
                    if args.policy == "diffusion" and args.actor_grad_clip > 0:  # K chained steps amplify gradients
                        record["actor_grad_norm"] = nn.utils.clip_grad_norm_(actor.parameters(), args.actor_grad_clip).item()
                    actor_optimizer.step()

                    if args.autotune:
                        # temperature (CleanRL): rises while the entropy estimate -log pi is below -|A|, falls above
                        with torch.no_grad():
                            _, log_pi = actor.get_action(data["observations"])
                        alpha_loss = (-log_alpha.exp() * (log_pi + target_entropy)).mean()

                        a_optimizer.zero_grad()
                        alpha_loss.backward()
                        a_optimizer.step()
                        alpha = log_alpha.exp().item()
                        record["alpha_loss"] = alpha_loss.item()
                record["actor_loss"], record["alpha"] = actor_loss.item(), alpha
                record["entropy"] = -log_pi.mean().item()  # the estimator's scale (per step for the diffusion)

            # update the target networks
            if global_step % args.target_network_frequency == 0:
                with torch.no_grad():
                    for param, target_param in zip(qf1.parameters(), qf1_target.parameters()):
                        target_param.data.copy_(args.tau * param.data + (1 - args.tau) * target_param.data)
                    for param, target_param in zip(qf2.parameters(), qf2_target.parameters()):
                        target_param.data.copy_(args.tau * param.data + (1 - args.tau) * target_param.data)
            update_time += time.perf_counter() - t0
            updates_timed += 1
            losses.append(record)

            if global_step % args.log_every < args.num_envs:
                for k, v in record.items():
                    if k not in ("update", "global_step"):
                        writer.add_scalar(f"losses/{k}", v, global_step)

        if global_step % args.log_every < args.num_envs:
            sps = (global_step - start_step) / (time.time() - start_time)
            writer.add_scalar("charts/SPS", sps, global_step)
            if updates_timed:
                writer.add_scalar("charts/updates_per_second", updates_timed / update_time, global_step)

        if args.eval_every and global_step % args.eval_every < args.num_envs and global_step < args.total_timesteps:
            eval_history.append((global_step, _log_eval(evaluate(actor, args, device, eval_env), writer, global_step)))

        if args.checkpoint_every and global_step % args.checkpoint_every < args.num_envs:
            # a checkpoint is an episode boundary for every env (see reset_envs): the cut episodes end as
            # truncations, which bootstrap, so nothing false enters the buffer
            obs = reset_envs(global_step)
            prev_done[:] = False
            torch.save(dict(run_name=run_name, args=vars(args), actor=actor.state_dict(), qf1=qf1.state_dict(),
                            qf2=qf2.state_dict(), qf1_target=qf1_target.state_dict(), qf2_target=qf2_target.state_dict(),
                            actor_optimizer=actor_optimizer.state_dict(), q_optimizer=q_optimizer.state_dict(),
                            log_alpha=log_alpha.detach().cpu(), a_optimizer=a_optimizer.state_dict(),
                            global_step=global_step, num_updates=num_updates, buffer=rb.state_dict(),
                            numpy_rng=rng.bit_generator.state, torch_rng=torch.get_rng_state(),
                            cuda_rng=torch.cuda.get_rng_state(device) if device.type == "cuda" else None),
                       f"{run_dir}/checkpoint.pt")  # fmt: skip

    progress.close()
    eval_history.append((global_step, _log_eval(evaluate(actor, args, device, eval_env), writer, global_step)))
    if args.save_model:
        model_path = f"{run_dir}/{args.exp_name}.cleanrl_model"
        torch.save({"actor": actor.state_dict(), "qf1": qf1.state_dict(), "qf2": qf2.state_dict(), "args": vars(args)},
                   model_path)  # fmt: skip
        print(f"model saved to {model_path}")
    envs.close()
    eval_env[0].close()
    writer.close()
    return {"losses": losses, "eval": eval_history, "run_dir": run_dir,
            "updates_per_second": updates_timed / update_time if update_time else 0.0,
            "env_steps_per_second": (global_step - start_step) / (time.time() - start_time)}  # fmt: skip


def _log_eval(returns: list[float], writer, global_step: int) -> list[float]:
    writer.add_scalar("eval/episodic_return", np.mean(returns), global_step)
    writer.add_scalar("eval/episodic_return_std", np.std(returns), global_step)
    print(f"eval at {global_step}: return {np.mean(returns):.1f} +- {np.std(returns):.1f}")
    return returns


def _progress(total: int, initial: int):
    from tqdm import tqdm  # noqa: PLC0415

    return tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, mininterval=2.0)


if __name__ == "__main__":
    train(tyro.cli(Args))
