"""One run of a reference agent: everything around its update equations.

``Run`` does what CleanRL writes out around the algorithm, in the same order every agent did it
inline: the run folder and TensorBoard writer, seeding, the device and precision, the vector env
and the replay buffer, the environment loop's bookkeeping (storing transitions by the boundary
rule, episode statistics, the gradient-update schedule), charts and the progress bar, periodic
evaluation, checkpoints and resume, and the final model. An agent's ``train()`` reads::

    run = Run(args)
    actor, qf = Actor(...).to(run.device), TwinCritic(...).to(run.device)
    run.load_networks(actor=actor, qf=qf)                  # --load-model
    ...targets, optimisers, temperatures...
    policy = lambda points, flow, rng: act(...)            # for evaluation (rng None: deterministic)
    if args.eval_only:
        return run.evaluate_only(policy)
    run.start(policy, qf_target=qf_target, q_optimizer=q_optimizer, ...)  # checkpointed state
    while run.global_step < args.total_timesteps:
        location, motion = ...the algorithm's exploration...
        run.step(location, motion)
        for update in run.updates():                        # utd gradient updates per env step
            data = run.rb.sample(args.batch_size, run.rng)
            ...the update equations...
            run.log(record)
        run.end_step()                                      # charts, evaluation, checkpoint
    return run.finish()

Every random draw has a fixed place, so a seed's numbers are fixed (tests/test_pinned_losses.py
pins them).

A run keeps its work: the final model is saved (``--no-save-model``: not), and SIGINT (Ctrl-C) or
SIGTERM stops it after the env step in progress with a checkpoint, the one command that resumes it
and exit status 0; the resumed run continues with the uninterrupted run's numbers. The run folder
``runs/{run_name}`` is made when training starts (its envs made) with the hyperparameters' table;
an evaluation-only run makes none.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import os
import random
import shlex
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import torch

from nonprehensile_rl.buffer import ReplayBuffer, fit_buffer_size, store_transitions
from nonprehensile_rl.cli import native_bf16
from nonprehensile_rl.envs import make_vector_env, vector_restore, vector_snapshot
from nonprehensile_rl.evaluation import evaluate, log_eval, print_eval_table, read_protocol
from nonprehensile_rl.memory import keep_freed_memory
from nonprehensile_rl.pointnet import cloud_geometry

os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # deterministic cuBLAS (read at its first call)

BAR_FIGURES = {  # logged figure -> its name in the progress bar
    "qf_loss": "qf_loss",
    "qf1_values": "q",
    "alpha_loc": "a_loc",
    "alpha_m": "a_m",
    "location_entropy": "H_loc",
    "motion_entropy": "H_m",
}


def progress_bar(total: int, initial: int):
    """A tqdm bar without tqdm's remaining time: its rate mixes the fast random warm-up with training.
    The postfix `eta` is the honest one (from the first update on; the 50th update also prints it)."""
    from tqdm import tqdm

    bar = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}, {rate_fmt}{postfix}]"
    return tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, mininterval=2.0, bar_format=bar)


def code_version() -> str:
    """The git commit of the checkout this library runs from, with "-dirty" when tracked files
    differ from it; "unknown" outside a git checkout. A run's ledger record names it, so that the
    record can be reproduced with the code that made it."""
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                check=True, timeout=10).stdout.strip()  # fmt: skip
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True, timeout=10).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return commit + ("-dirty" if dirty else "")


def _state_of(obj):
    """What a checkpoint stores of a network, optimiser or tensor (a temperature's log)."""
    return obj.detach().cpu() if isinstance(obj, torch.Tensor) else obj.state_dict()


def _restore(obj, state) -> None:
    if isinstance(obj, torch.Tensor):
        with torch.no_grad():
            obj.copy_(state)
    else:
        obj.load_state_dict(state)


class Run:
    """The bookkeeping of one training (or evaluation) run of an agent; see the module docstring.

    Attributes an agent reads: ``args``, ``device``, ``rng`` (the numpy generator of actions and
    batch sampling), ``rb`` (the replay buffer), ``obs`` (the vector env's latest observation),
    ``global_step`` (env steps so far, all envs together), ``num_updates``, ``writer``.
    """

    def __init__(self, args):
        self.args = args
        run_name = f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"
        self.resume = torch.load(args.resume, map_location="cpu", weights_only=False) if args.resume else None
        if self.resume is not None:
            if "env_snapshots" not in self.resume:
                raise ValueError(f"resume: {args.resume} holds no env snapshots (a checkpoint format this version "
                                 "does not resume)")  # fmt: skip
            run_name = self.resume["run_name"]  # continue writing into the stopped run's folder
        self.run_name, self.run_dir = run_name, f"runs/{run_name}"
        if args.track and not args.eval_only:
            import wandb

            wandb.init(
                project=args.wandb_project_name,
                entity=args.wandb_entity,
                sync_tensorboard=True,
                config=vars(args),
                name=run_name,
                monitor_gym=True,
                save_code=True,
            )
        self._writer, self._given_args = None, args  # the hyperparameters' table: the arguments as given
        self.stop_signal: int | None = None  # SIGINT or SIGTERM received: stop after this env step
        self._handlers: dict = {}

        # TRY NOT TO MODIFY: seeding
        random.seed(args.seed)
        np.random.seed(args.seed)
        torch.manual_seed(args.seed)
        torch.backends.cudnn.deterministic = args.torch_deterministic
        # warn_only: a CUDA op without a deterministic kernel warns instead of stopping the run (CPU is exact)
        torch.use_deterministic_algorithms(args.torch_deterministic, warn_only=True)
        # deterministic mode otherwise fills every new tensor with NaN first: a third of a CPU update
        torch.utils.deterministic.fill_uninitialized_memory = False
        self.rng = np.random.default_rng(args.seed)  # actions and batch sampling
        if args.torch_threads:
            torch.set_num_threads(args.torch_threads)
        keep_freed_memory()  # no page faults on the update's large blocks (nonprehensile_rl/memory.py)
        self.device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
        if args.bf16 and self.device.type == "cpu" and not native_bf16():  # e.g. a bf16 run resumed elsewhere
            print("warning: bf16 autocast on a CPU without native bf16 is emulated, ~10x slower: pass --no-bf16")
        self.networks: dict = {}
        self.eval_envs: dict = {}

    @property
    def writer(self):
        """The run's TensorBoard writer, made (with the run folder and the hyperparameters' table)
        on first use."""
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(self.run_dir)
            # checkpoint_rule: the ledgers' name for how checkpoints treat the running episodes
            rows = {**vars(self._given_args), "checkpoint_rule": "snapshot", "code_version": code_version()}
            self._writer.add_text(
                "hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in rows.items())
            )
        return self._writer

    def _close_writer(self) -> None:
        if self._writer is not None:
            self._writer.close()

    def amp(self):
        """The learner's autocast context: bf16 hidden layers under --bf16, else a no-op."""
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.args.bf16)

    @property
    def paper_on_cpu(self) -> bool:
        """The paper's (GPU) setting started on a machine without CUDA."""
        return self.device.type == "cpu" and self.args.preset == "paper" and self.args.net == "paper"

    def load_networks(self, **networks) -> None:
        """The networks the model file holds (``--save-model``), by name, e.g. actor=..., qf=...;
        with --load-model their saved weights are loaded now (before the targets copy them)."""
        self.networks = networks
        if self.args.load_model:
            model = torch.load(self.args.load_model, map_location=self.device, weights_only=False)
            for name, net in networks.items():
                net.load_state_dict(model[name])

    def banner(self, backbone, extra: str = "") -> None:
        """One line: the network, its size, the points, the device, the precision and the threads."""
        args, N = self.args, self.args.num_points
        threads = torch.get_num_threads()
        print(
            f"{args.exp_name}: net {args.net}, {sum(p.numel() for p in backbone.parameters()) / 1e6:.2f} M "
            f"parameters per backbone, {N} + {N} points, {extra + ', ' if extra else ''}device {self.device}, "
            f"{'bf16 autocast' if args.bf16 else 'float32'}, {threads} torch thread{'s' * (threads != 1)}"
        )

    def evaluate(self) -> dict:
        episodes = read_protocol(self.args.eval_protocol) if self.args.eval_protocol else None
        return evaluate(self.policy, self.args, self.device, self.eval_envs, tuple(self.networks.values()), episodes,
                        stochastic=self.args.eval_mode == "stochastic")  # fmt: skip

    def evaluate_only(self, policy) -> dict:
        """--eval-only: the policy's table per split, nothing trained; --eval-out: every episode."""
        self.policy = policy
        results = self.evaluate()
        print_eval_table(results, os.path.basename(self.args.load_model or "untrained"))
        if self.args.eval_out:
            Path(self.args.eval_out).write_text(json.dumps({"model": self.args.load_model, "results": results}))
        self._close_writer()
        return {"losses": [], "eval": [(0, results)], "run_dir": self.run_dir}

    # ------------------------------------------------------------------------------- the loop
    def start(self, policy, **training_state) -> None:
        """Make the envs and the buffer, restore a --resume checkpoint, reset the envs.

        policy: the evaluation policy, (points (1, 2N, 3), flow (1, 2N, 3), rng) -> (location (1,),
        motion (1, 3)) numpy arrays, deterministic when rng is None (``evaluation.Policy``). training_state: by name, every target network,
        optimiser and temperature (a tensor) that a checkpoint must hold beside the networks."""
        args, N = self.args, self.args.num_points
        self.policy, self.state = policy, {**self.networks, **training_state}
        self.envs = make_vector_env(args, self.run_name)
        self.writer.flush()  # the run folder and its hyperparameters: the events' clock starts with training
        buffer_size = fit_buffer_size(args)
        self.args = args = dataclasses.replace(args, buffer_size=buffer_size)  # in use; also in checkpoints
        self.rb = ReplayBuffer(buffer_size, N, args.num_envs, self.device)
        print(
            f"replay buffer: {buffer_size} transitions, up to "
            f"{ReplayBuffer.bytes_needed(buffer_size, N, args.num_envs) / 1e9:.2f} GB when full"
        )
        print(
            f"{args.learning_starts} uniform random env steps first, then {args.utd} updates per env step; "
            "the ETA (eta in the bar) comes with the first update"
        )
        self.probe_s = self._probe_update() if self.paper_on_cpu else None

        self.global_step, self.num_updates, self.update_credit = 0, 0, 0.0
        self.physics_errors = 0  # training episodes a diverged simulation ended (their last transition dropped)
        resume = self.resume
        if resume is not None:  # everything the checkpoint holds, the envs' episodes included
            for name, obj in self.state.items():
                _restore(obj, resume[name])
            if resume["buffer"] is not None:
                self.rb.load_state_dict(resume["buffer"])
            self.global_step, self.num_updates, self.update_credit = (
                resume["global_step"],
                resume["num_updates"],
                resume["update_credit"],
            )
            self.physics_errors = resume.get("physics_errors", 0)  # a checkpoint without the counter: none counted
            self.rng.bit_generator.state = resume["numpy_rng"]
            torch.set_rng_state(resume["torch_rng"])
            if resume.get("cuda_rng") is not None and self.device.type == "cuda":
                torch.cuda.set_rng_state(resume["cuda_rng"], self.device)
            print(f"resumed {args.resume} at env step {self.global_step}, update {self.num_updates}")

        # TRY NOT TO MODIFY: start the game
        self.prev_done = np.zeros(args.num_envs, bool)
        self.episode_stats = {"success": [], "distance": []}
        if resume is not None:  # the episodes the checkpoint was in
            vector_restore(self.envs, resume["env_snapshots"], resume["prev_done"])
            self.obs, self.prev_done = resume["obs"], np.array(resume["prev_done"])
            self.episode_stats = resume["episode_stats"]
        else:
            self.obs = self._reset_envs(self.global_step)
        if resume is not None and resume["buffer"] is not None:
            self.obs_ids = np.array(resume["obs_ids"])  # these observations are already in the buffer
        else:
            self.obs_ids = np.array([self.rb.add_obs(self.obs["points"][i], self.obs["goal_flow"][i]) for i in range(args.num_envs)])
        self.losses, self.eval_history = [], []
        self.latest: dict = {}  # the newest value of every logged figure, for the progress bar
        self.start_time, self.start_step, self.update_time, self.updates_timed = time.time(), self.global_step, 0.0, 0
        self.progress = progress_bar(args.total_timesteps, self.global_step)
        self._catch_stop_signals()

    def _reset_envs(self, step: int):
        """Reset every env with a seed derived from (seed, step): the start of a run (step 0)."""
        seed = int(np.random.SeedSequence([self.args.seed, step]).generate_state(1)[0] % 2**31)
        obs, _ = self.envs.reset(seed=seed)
        return obs

    def step(self, location: np.ndarray, motion: np.ndarray) -> None:
        """One vector-env step with the hybrid actions location (num_envs,) int64, motion (num_envs, 3)
        float32; its transitions go to the buffer by the boundary rule (``store_transitions``)."""
        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, infos = self.envs.step({"location": location, "motion": motion})
        self.global_step += self.args.num_envs
        self.progress.update(self.args.num_envs)
        diverged = store_transitions(
            self.rb, self.obs_ids, self.prev_done, next_obs, location, motion, rewards, terminations, infos
        )
        done = (terminations | truncations) & ~self.prev_done
        for i in diverged:  # the physics' failure, not the policy's: said, counted, charted
            self.physics_errors += 1
            self.progress.write(
                f"env {i} at env step {self.global_step}: the simulation diverged ({infos['physics_error'][i]}); "
                f"the episode ends and its last transition is not stored ({self.physics_errors} so far)"
            )
        for i in np.flatnonzero(done):
            self.episode_stats["success"].append(float(infos["is_success"][i]))
            self.episode_stats["distance"].append(float(infos["distance"][i]))
        self.prev_done = terminations | truncations
        self.obs = next_obs
        if self.probe_s is not None and self.global_step - self.start_step == 20 * self.args.num_envs:
            self._paper_on_cpu_eta()

    def updates(self):
        """The gradient updates due after this env step (``utd`` per env transition once learning
        has started, the fractional part carried over); yields each update's number (1, 2, ...)."""
        args = self.args
        if not (self.global_step > args.learning_starts and len(self.rb) >= args.batch_size):
            return
        self.update_credit += args.utd * args.num_envs
        while self.update_credit >= 1.0:
            self.update_credit -= 1.0
            t0 = time.perf_counter()
            self.num_updates += 1
            yield self.num_updates
            self.update_time += time.perf_counter() - t0
            self.updates_timed += 1
            # an honest ETA: tqdm's rate so far is mostly the warm-up's (no updates)
            if self.updates_timed == 50:
                env_rate, ups, eta = self.rates()
                self.progress.write(
                    f"{env_rate:.1f} env steps/s, {ups:.2f} updates/s: about "
                    f"{eta / 3600:.1f} h ({eta / 60:.0f} min) to go for {args.total_timesteps} env steps"
                )

    def log(self, record: dict) -> None:
        """Keep one update's record (the losses the tests compare) and write it to TensorBoard every
        ``log_every`` updates."""
        self.losses.append(record)
        self.latest.update(record)
        if self.num_updates % self.args.log_every == 0:
            for k, v in record.items():
                if k not in ("update", "global_step"):
                    self.writer.add_scalar(f"losses/{k}", v, self.global_step)

    def rates(self) -> tuple[float, float, float]:
        """env steps/s and updates/s, measured apart (tqdm's rate mixes in the warm-up), and the
        seconds still to go at these rates; needs at least one timed update."""
        env_rate = (self.global_step - self.start_step) / max(time.time() - self.start_time - self.update_time, 1e-9)
        ups = self.updates_timed / self.update_time
        return env_rate, ups, (self.args.total_timesteps - self.global_step) * (1 / env_rate + self.args.utd / ups)

    def end_step(self) -> None:
        """After an env step and its updates: charts every log interval, the evaluation every
        ``eval_every`` env steps and the checkpoint every ``checkpoint_every``."""
        args, global_step = self.args, self.global_step
        if global_step % (args.log_every * args.num_envs) < args.num_envs:
            sps = (global_step - self.start_step) / (time.time() - self.start_time)
            ups = self.updates_timed / self.update_time if self.update_time else 0.0
            self.writer.add_scalar("charts/SPS", sps, global_step)
            self.writer.add_scalar("charts/updates_per_second", ups, global_step)
            self.writer.add_scalar("charts/physics_errors", self.physics_errors, global_step)
            postfix = {"sps": f"{sps:.1f}", "ups": f"{ups:.1f}", "buffer": len(self.rb)}
            if self.episode_stats["success"]:
                self.writer.add_scalar("charts/success_rate", np.mean(self.episode_stats["success"]), global_step)
                self.writer.add_scalar("charts/final_distance", np.mean(self.episode_stats["distance"]), global_step)
                postfix["success"] = f"{np.mean(self.episode_stats['success']):.2f}"
                self.episode_stats = {"success": [], "distance": []}
            for key, short in BAR_FIGURES.items():
                if key in self.latest:
                    postfix[short] = f"{self.latest[key]:.3g}"
            if self.updates_timed:
                postfix["eta"] = f"{self.rates()[2] / 3600:.1f}h"
            self.progress.set_postfix(postfix)

        if args.eval_every and global_step % args.eval_every < args.num_envs and global_step < args.total_timesteps:
            self.eval_history.append((global_step, log_eval(self.evaluate(), self.writer, global_step)))

        if args.checkpoint_every and global_step % args.checkpoint_every < args.num_envs:
            self.checkpoint()
        if self.stop_signal is not None:
            self._stop()

    # ------------------------------------------------------------------------------- stopping
    def _catch_stop_signals(self) -> None:
        """From now until the run ends, SIGINT and SIGTERM stop it after the env step in progress
        (``_stop``); a second one stops at once, without a checkpoint."""
        if threading.current_thread() is not threading.main_thread():  # signals reach the main thread only
            return

        def stop(signum, frame):
            name = signal.Signals(signum).name
            if self.stop_signal is not None:
                raise SystemExit(f"{name} again: stopped without a checkpoint")
            self.stop_signal = signum
            self.progress.write(f"{name}: stopping after this env step with a checkpoint (again: stop at once)")

        for signum in (signal.SIGINT, signal.SIGTERM):
            self._handlers[signum] = signal.signal(signum, stop)

    def _restore_signals(self) -> None:
        for signum, handler in self._handlers.items():
            signal.signal(signum, handler)
        self._handlers = {}

    def resume_command(self) -> str:
        """The command that continues this run from its checkpoint."""
        agent = Path(inspect.getfile(type(self.args))).resolve()
        try:
            agent = agent.relative_to(Path.cwd())
        except ValueError:
            pass
        return shlex.join(["python", str(agent), "--resume", f"{self.run_dir}/checkpoint.pt"])

    def _stop(self) -> None:
        """Write the checkpoint, print the command that resumes it and exit with status 0."""
        args = self.args
        if not (args.checkpoint_every and self.global_step % args.checkpoint_every < args.num_envs):
            self.checkpoint()  # (unless this step's periodic one was just written)
        self.progress.close()
        self.envs.close()
        for env in self.eval_envs.values():
            env.close()
        self._close_writer()
        self._restore_signals()
        name = signal.Signals(self.stop_signal).name
        print(f"{name} at env step {self.global_step} of {args.total_timesteps}: checkpoint {self.run_dir}/"
              f"checkpoint.pt{'' if args.checkpoint_buffer else ' (without the replay buffer)'}; resume with:")  # fmt: skip
        print(f"  {self.resume_command()}")
        raise SystemExit(0)

    def checkpoint(self) -> None:
        """Write ``runs/{run_name}/checkpoint.pt``: every network, optimiser and temperature, the
        counters, both random generators, the buffer, and the envs as they are: every worker's
        snapshot (``Resumable``), their last observations and which of them reset next. Writing it
        changes nothing in the run: resumed from it, a run continues with exactly the numbers of
        the same run without checkpoints."""
        os.makedirs(self.run_dir, exist_ok=True)
        torch.save(
            {
                "env_snapshots": vector_snapshot(self.envs),
                "obs": {k: np.array(v) for k, v in self.obs.items()},
                "prev_done": self.prev_done.copy(),
                "episode_stats": copy.deepcopy(self.episode_stats),
                "run_name": self.run_name,
                "args": vars(self.args),
                **{name: _state_of(obj) for name, obj in self.state.items()},
                "global_step": self.global_step,
                "num_updates": self.num_updates,
                "update_credit": self.update_credit,
                "physics_errors": self.physics_errors,
                "numpy_rng": self.rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(),
                "cuda_rng": torch.cuda.get_rng_state(self.device) if self.device.type == "cuda" else None,
                "buffer": self.rb.state_dict() if self.args.checkpoint_buffer else None,
                "obs_ids": self.obs_ids.tolist(),
            },
            f"{self.run_dir}/checkpoint.pt.tmp",
        )
        # atomic: a run killed while writing keeps its previous checkpoint, whole
        os.replace(f"{self.run_dir}/checkpoint.pt.tmp", f"{self.run_dir}/checkpoint.pt")

    def finish(self) -> dict:
        """The final evaluation, the model file (unless --no-save-model), and the run's figures:
        {"losses": [record per update], "eval": [(step, results)], "run_dir", "updates_per_second",
        "env_steps_per_second", "physics_errors" (training episodes a diverged simulation ended)}."""
        args = self.args
        self._restore_signals()  # Ctrl-C during the final evaluation: KeyboardInterrupt (cli.main: one line)
        self.progress.close()
        self.eval_history.append((self.global_step, log_eval(self.evaluate(), self.writer, self.global_step)))
        if args.save_model:
            os.makedirs(self.run_dir, exist_ok=True)
            model_path = f"{self.run_dir}/{args.exp_name}.cleanrl_model"
            torch.save({**{name: net.state_dict() for name, net in self.networks.items()}, "args": vars(args)}, model_path)
            print(f"model saved to {model_path}")
        self.envs.close()
        for env in self.eval_envs.values():
            env.close()
        self._close_writer()
        return {
            "losses": self.losses,
            "eval": self.eval_history,
            "run_dir": self.run_dir,
            "updates_per_second": self.updates_timed / self.update_time if self.update_time else 0.0,
            "env_steps_per_second": (self.global_step - self.start_step) / (time.time() - self.start_time),
            "physics_errors": self.physics_errors,
        }

    # ------------------------------------------------------------------------------- the paper setting on a CPU
    def _probe_update(self) -> float:
        """Seconds of one update, estimated before the first one: a forward and backward pass of
        every backbone on a batch of random clouds (copies of the networks, under a forked RNG:
        nothing of the run changes), times 1.5 for the target passes. A rough figure."""
        args, N = self.args, self.args.num_points
        with torch.random.fork_rng(devices=[]):
            points = torch.rand(args.batch_size, 2 * N, 3, device=self.device)
            flow = torch.zeros_like(points)
            backbones = [copy.deepcopy(net.backbone) for net in self.networks.values()]
            seconds = 0.0
            for _ in range(2):  # the first pass pays one-time costs (allocation, kernel set-up)
                t0 = time.perf_counter()
                geo = cloud_geometry(points, N, args.net)
                for backbone in backbones:
                    with self.amp():
                        backbone(points, flow, geo).float().sum().backward()
                seconds = time.perf_counter() - t0
            return 1.5 * seconds

    def _paper_on_cpu_eta(self) -> None:
        args = self.args
        env_rate = (self.global_step - self.start_step) / max(time.time() - self.start_time, 1e-9)
        updates = args.utd * max(args.total_timesteps - args.learning_starts, 0)
        eta = (args.total_timesteps - self.global_step) / env_rate + updates * self.probe_s
        self.progress.write(
            f"note: this is the paper's GPU setting (net paper, {args.num_points} + {args.num_points} points, "
            f"utd {args.utd}) on a CPU without CUDA: about {eta / 3600:.0f} h ({eta / 86400:.1f} days) to go "
            f"({self.probe_s:.1f} s per update, estimated now); for a CPU-sized run use --preset cpu"
        )
