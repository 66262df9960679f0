"""Which motion-entropy estimator keeps a chain agent's executed motion near its entropy target?

Diff-HySAC and Con-HySAC tune their motion temperature alpha_m so that an ESTIMATE of the motion
policy's entropy meets the target -|A| = -3 nats (``--motion-entropy``): ``path``, the paper's
log-likelihood of the sampled chain path per step, or ``last_step``, the last step's Gaussian
with the tanh Jacobian, whose expectation bounds the executed motion's entropy from below
(``agents/diff_hysac.py``, ``DiffusionMotion.chain``). An estimate that credits noise the later
steps wash out meets the target while the executed motion is far narrower, and the entropy term
that makes the agent max-entropy is then effectively off. This experiment reads finished runs
(the ``--save-model`` folders of ``agents/diff_hysac.py`` and ``agents/con_hysac.py``, any
``--exp-name``; the agent is the one whose name the model file's starts with) and reports, per run:

- the motion temperature over training (TensorBoard ``losses/alpha_m``): its final value and its
  minimum (a collapse shows as a fall by orders of magnitude);
- the estimate the temperature was tuned on (``losses/motion_entropy``, the batch mean of
  -log pi_m under the location policy), final value, against the target -3;
- on the final model, at ``--states`` fixed start states (``env.reset(seed=s)``, s = 0, 1, ...)
  and the location policy's most probable point i*: ``--samples`` motions from the chain, the
  run's own estimate -mean log pi_m of them, and the density-free Kozachenko-Leonenko kNN entropy
  of the EXECUTED motions (``experiments/diversity.py``'s ``knn_entropy``; it reads about 0.1
  nats high at the box's faces), each averaged over the states;
- the final evaluation's success and the mean of the last three evaluations (the curve's noise
  is a few episodes), env steps, wall time, updates/s, machine and precision (``read_run``);
- the final model's success on ``--episodes`` episodes with its Wilson 95 % interval, of the
  deterministic policy and of the stochastic one (``benchmarks/final_eval.py``'s evaluation, the
  agent's own ``--eval-only --eval-mode``; the runs' own evaluations are 20 deterministic
  episodes, whose interval cannot tell 0.75 from 0.95).

    python experiments/motion_entropy.py runs/PoseAlignCubePlanar-v0__diff_hysac_path__1__* \\
        runs/PoseAlignCubePlanar-v0__diff_hysac_last_step__1__* --ledger docs/results/motion_entropy_PoseAlignCubePlanar-v0.json \\
        --figure docs/motion_entropy_PoseAlignCubePlanar-v0.png

The ledger (``--ledger``) is a ``"kind": "table"`` one, rendered on the results page;
``--figure`` draws every run of the ledger (or of this call, without one) over training: alpha_m
on a log scale and the estimate against its target.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import nonprehensile_gym  # noqa: F401  (registers the env ids)
from benchmarks import common, final_eval, learning
from experiments import diversity
from nonprehensile_rl.envs import env_kwargs, to_tensor

AGENTS = ("diff_hysac", "con_hysac")
TARGET = -3.0  # -|A| nats: the motion's target entropy in both agents
COLUMNS = ("run", "agent", "estimator", "env steps", "alpha_m final (min)", "estimate final (target -3)",
           "at i*: estimate / kNN of the executed motion", "success final (last 3 evals)",
           "final model: success [95 %] (episodes)", "stochastic: success [95 %]", "wall time",
           "updates/s")  # fmt: skip
EVAL_MODES = {"deterministic": "final_model", "stochastic": "final_model_stochastic"}
"""The final model's two evaluations and their record fields: the deterministic policy (the
noise-free chain) and the stochastic one (the chain as it explores). An estimator changes the
chain's noise, so the noise-free chain alone could hide what it did to the policy that is run."""


@torch.no_grad()
def entropy_at_best(module, args, actor, env, states: int, samples: int) -> tuple[float, float]:
    """(the run's own estimate -mean log pi_m, the kNN entropy of the executed motions), in nats,
    each the mean over ``states`` start states of ``samples`` motions at the most probable point."""
    own, knn = [], []
    for seed in range(states):
        obs, _ = env.reset(seed=seed)
        points, flow = to_tensor({k: v[None] for k, v in obs.items()}, "cpu")
        out = diversity.actor_outputs(module, args, actor, points, flow)
        best = int(out[0][0].float().argmax())
        feature = out[1][0, best].float()
        torch.manual_seed(seed)
        motion, log_prob = module.sample_motion(actor.motion, feature.expand(samples, feature.shape[-1]),
                                                args.motion_entropy)  # fmt: skip
        own.append(float(-log_prob.mean()))
        knn.append(diversity.knn_entropy(motion.numpy()))
    return float(np.mean(own)), float(np.mean(knn))


def measure(run: Path, states: int, samples: int, episodes: int) -> dict:
    """The figures of one finished run folder (module docstring)."""
    models = sorted(run.glob("*.cleanrl_model"))
    if len(models) != 1:
        raise ValueError(f"run: {run} holds {len(models)} model files, needs exactly one (a finished --save-model run)")
    name = common.agent_of_model(models[0], AGENTS)
    module = common.load_agent(name, allowed=AGENTS)
    args = common.saved_args(module, models[0])
    actor = common.build_actor(module, args)
    actor.load_state_dict(torch.load(models[0], map_location="cpu", weights_only=False)["actor"])
    actor.eval()
    env = gym.make(args.env_id, **env_kwargs(args))
    own, knn = entropy_at_best(module, args, actor, env, states, samples)
    env.close()
    finals = dict.fromkeys(EVAL_MODES.values())
    for mode, slot in EVAL_MODES.items() if episodes else ():
        results = final_eval.evaluate_model(name, models[0], episodes, threads=1, mode=mode)
        finals[slot] = final_eval.summarise([x for r in results.values() for x in r["success"]],
                                            [x for r in results.values() for x in r["distance"]])  # fmt: skip
    info = learning.read_run(run, series_tags=("losses/alpha_m", "losses/motion_entropy"))
    alpha = [v for _, v in info["series"]["losses/alpha_m"]]
    estimate = [v for _, v in info["series"]["losses/motion_entropy"]]
    evals = [v for _, v in info["eval_success"]]
    if not (alpha and estimate and evals):
        raise ValueError(f"run: {run} has no alpha_m, motion_entropy or evaluation series in its TensorBoard files")
    return {
        "run": run.name, "agent": name, "estimator": args.motion_entropy, "env_id": args.env_id, "seed": args.seed,
        "env_steps": info.get("env_steps"), "alpha_m_final": alpha[-1], "alpha_m_min": min(alpha),
        "estimate_final": estimate[-1], "estimate_at_best": own, "knn_at_best": knn,
        "success_final": evals[-1], "success_last3": float(np.mean(evals[-3:])), **finals,
        "wall_time_s": info.get("wall_time_s"), "updates_per_s": info.get("updates_per_s"),
        "precision": info.get("precision"), "code_version": info.get("code_version"),
        "series": {"alpha_m": info["series"]["losses/alpha_m"], "motion_entropy": info["series"]["losses/motion_entropy"]},
    }  # fmt: skip


def interval(f: dict | None) -> str | None:
    """"success [lo, hi]" of a ``final_eval.summarise`` result, None for none."""
    return None if f is None else f"{f['success']:.2f} [{f['lo']:.2f}, {f['hi']:.2f}]"


def row(r: dict) -> dict:
    """The ledger's display row of ``measure``'s record: the columns of ``COLUMNS`` only (the raw
    record, with its series, is kept beside it under the ledger's "records")."""
    wall = r["wall_time_s"]
    return {
        "run": r["run"],
        "agent": common.AGENT_NAMES[r["agent"]],
        "estimator": r["estimator"],
        "env steps": r["env_steps"],
        "alpha_m final (min)": f"{r['alpha_m_final']:.2g} ({r['alpha_m_min']:.2g})",
        "estimate final (target -3)": f"{r['estimate_final']:.2f}",
        "at i*: estimate / kNN of the executed motion": f"{r['estimate_at_best']:.2f} / {r['knn_at_best']:.2f}",
        "success final (last 3 evals)": f"{r['success_final']:.2f} ({r['success_last3']:.2f})",
        "final model: success [95 %] (episodes)": f"{interval(f)} ({f['episodes']})" if (f := r["final_model"]) else None,
        "stochastic: success [95 %]": interval(r["final_model_stochastic"]),
        "wall time": f"{wall / 3600:.1f} h" if wall else None,
        "updates/s": f"{r['updates_per_s']:.2f}" if r.get("updates_per_s") else None,
    }


def plot(records: list[dict], path: Path) -> None:
    """Two panels over env steps, one line per ``measure`` record (colour: agent, darker for a later
    seed; style: estimator): the motion temperature alpha_m (log scale) and the estimate it is tuned
    on, with the target TARGET."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"diff_hysac": plt.get_cmap("Blues"), "con_hysac": plt.get_cmap("Oranges")}
    seeds = sorted({r["seed"] for r in records})
    shade = {s: 0.75 + 0.25 * i / max(1, len(seeds) - 1) for i, s in enumerate(seeds)}  # seed -> colour-map value
    styles = {"path": "--", "last_step": "-"}
    fig, (ax_alpha, ax_est) = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
    for r in records:
        label = f"{common.AGENT_NAMES[r['agent']]}, {r['estimator']} (seed {r['seed']})"
        for ax, key in ((ax_alpha, "alpha_m"), (ax_est, "motion_entropy")):
            steps, values = zip(*r["series"][key])
            ax.plot(steps, values, styles[r["estimator"]], label=label, lw=1.2,
                    color=colours[r["agent"]](shade[r["seed"]]))
    ax_alpha.set(yscale="log", xlabel="env steps", ylabel="alpha_m", title="motion temperature")
    ax_est.axhline(TARGET, color="k", lw=0.8, ls=":", label=f"target {TARGET:g}")
    ax_est.set(xlabel="env steps", ylabel="nats", title="the estimate alpha_m is tuned on")
    ax_est.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="finished run folders of diff_hysac or con_hysac")
    parser.add_argument("--states", type=int, default=20, help="fixed start states (reset seeds 0..n-1)")
    parser.add_argument("--samples", type=int, default=256, help="motions sampled per state at i*")
    parser.add_argument("--episodes", type=int, default=200,
                        help="episodes of each of the final model's evaluations, deterministic and stochastic (0: none)")  # fmt: skip
    parser.add_argument("--ledger", type=Path, default=None, help="write (or update) this ledger")
    parser.add_argument("--figure", type=Path, default=None, help="draw the runs over training into this PNG")
    a = parser.parse_args(argv)
    if a.states < 1:
        raise ValueError(f"--states: must be >= 1, got {a.states}")
    if a.samples < 4:
        raise ValueError(f"--samples: must be >= 4 (the kNN estimate's k = 3 neighbours), got {a.samples}")
    if a.episodes < 0:
        raise ValueError(f"--episodes: must be >= 0 (0: no final evaluation), got {a.episodes}")
    torch.set_num_threads(1)
    records = [measure(run, a.states, a.samples, a.episodes) for run in a.runs]
    env_ids = {r["env_id"] for r in records}
    if len(env_ids) != 1:
        raise ValueError(f"runs: compare runs of one task, got {sorted(env_ids)}")
    print("| " + " | ".join(COLUMNS) + " |\n|" + "---|" * len(COLUMNS))
    for r in records:
        shown = row(r)
        print("| " + " | ".join(str(shown[c]) for c in COLUMNS) + " |")
    if a.ledger:
        env_id = env_ids.pop()
        book = common.read_ledger(a.ledger, env_id)
        kept = [r for r in book.get("records", []) if r["run"] not in {x["run"] for x in records}]
        book.update({
            "kind": "table", "title": f"Motion-entropy estimators of the chain agents ({env_id})",
            "command": "python experiments/motion_entropy.py <run folders> --ledger " + str(a.ledger),
            "budget": (f"each run's own (env steps column); at i*: {a.states} fixed start states x {a.samples} "
                       f"motions at the location policy's most probable point, kNN: Kozachenko-Leonenko, k = 3; "
                       f"final model: {a.episodes} episodes (reset seeds 100000 + episode) of the deterministic policy "
                       f"and as many of the stochastic one; "
                       f"target entropy {TARGET:g} nats"),
            "machine": learning.machine(), "precision": ", ".join(sorted({r["precision"] or "?" for r in records})),
            "columns": list(COLUMNS),
        })  # fmt: skip
        records = sorted(kept + records, key=lambda r: (r["agent"], r["estimator"], r["seed"]))
        book["records"], book["runs"] = records, [row(r) for r in records]  # the figure: every run of the ledger
        common.write_ledger(a.ledger, book)
        print(f"wrote {a.ledger}")
    if a.figure:
        plot(records, a.figure)
        print(f"wrote {a.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
