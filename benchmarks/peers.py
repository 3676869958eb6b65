"""Brax's own PPO trainer on our environments, beside our env-only, rollout+model and
train_step figures, all measured in one process (so the ratios compare on one card).

    python -m benchmarks.peers --env findbox [--num-envs 2048] [--preset auto] [--quick]
                               [--out benchmarks/results] [--code SHA]

For each num_envs: ``steps_per_sec.measure_row`` times our three parts (train_step in its
PPO phase), then ``brax.training.agents.ppo.train`` trains on ``envs.brax_adapter.BraxEnv``
of the same env (same preset env overrides, num_envs and episode length). Brax's PPO is set
to do the same work per update as ours (``brax_ppo_kwargs``): one unroll of episode_length
steps per env per training step, our minibatches, epochs, learning rate, discount, GAE
lambda, clip, entropy coefficient, gradient clip, hidden sizes and observation
normalisation. Brax's SPS is its own ``training/sps`` of the second training epoch (the
first compiles); evaluations are off. Rows are merged (by env, num_envs, card) into
``<out>/peers_<card>.json``, written after each row, as a list of
{"env", "num_envs", ``benchmarks.common.metadata()`` (card, date, code, ...), "env_only_sps",
"rollout_with_model_sps", "train_step_sps", "brax_ppo_sps", ...}. ``--quick`` is a CPU smoke size: one timed call
per part and one Brax training step per epoch. ``--reference-env-overrides`` adds the
env-only figure of other env settings (``env_only_reference_sps``) from the same process.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
import time
from pathlib import Path

import envs
from benchmarks import common, steps_per_sec
from domcur_jax.config import TrainConfig
from envs.brax_adapter import BraxEnv, install_jax_compat
from experiments.configs import presets


@dataclasses.dataclass(frozen=True)
class Timing:
    """How long each side is timed: our parts' calls, Brax's training steps per epoch."""

    repeats: int = 3
    warmup_calls: int = 1
    brax_steps_per_epoch: int = 2


QUICK = Timing(repeats=1, warmup_calls=0, brax_steps_per_epoch=1)


def brax_ppo_kwargs(env, config: TrainConfig, steps_per_epoch: int) -> dict:
    """``ppo.train`` arguments doing our train_step's PPO work per training step, 2 epochs."""
    from brax.training.agents.ppo import networks

    ppo = config.ppo
    n = config.num_envs
    if n % ppo.minibatches:
        raise ValueError(f"num_envs {n} must be divisible by ppo.minibatches {ppo.minibatches}")
    per_training_step = n * env.episode_length
    return dict(
        num_timesteps=2 * steps_per_epoch * per_training_step,
        num_evals=3,  # the initial "eval" (skipped) + 2 training epochs
        run_evals=False,
        num_eval_envs=8,  # the evaluator is built (its reset compiled) even when not run
        num_envs=n,
        episode_length=env.episode_length,
        unroll_length=env.episode_length,
        batch_size=n // ppo.minibatches,
        num_minibatches=ppo.minibatches,
        num_updates_per_batch=ppo.epochs,
        learning_rate=ppo.learning_rate,
        discounting=ppo.gamma,
        gae_lambda=ppo.gae_lambda,
        clipping_epsilon=ppo.clip,
        entropy_cost=ppo.entropy_coef,
        max_grad_norm=ppo.max_grad_norm,
        normalize_observations=True,
        network_factory=functools.partial(
            networks.make_ppo_networks, policy_hidden_layer_sizes=tuple(ppo.hidden),
            value_hidden_layer_sizes=tuple(ppo.hidden),
        ),
        seed=0,
    )


def brax_ppo_sps(env, config: TrainConfig, steps_per_epoch: int) -> dict:
    """Brax's PPO on ``BraxEnv(env)``: SPS of the second epoch, wall time of the first."""
    from brax.training.agents.ppo import train as ppo_train

    install_jax_compat()
    epochs: list[dict] = []
    t0 = time.perf_counter()
    ppo_train.train(
        BraxEnv(env), progress_fn=lambda step, m: epochs.append({"step": int(step), **m}),
        **brax_ppo_kwargs(env, config, steps_per_epoch),
    )
    total_s = time.perf_counter() - t0
    if len(epochs) != 2:
        raise RuntimeError(f"expected 2 Brax training epochs, got {len(epochs)}")
    return {
        "brax_ppo_sps": float(epochs[1]["training/sps"]),
        "brax_first_epoch_s": float(epochs[0]["training/walltime"]),
        "brax_total_s": round(total_s, 1),
        "brax_env_steps": epochs[1]["step"],
    }


def peer_row(env_name: str, env, config: TrainConfig, timing: Timing, meta: dict,
             reference_env=None) -> dict:
    """One row: our three parts and Brax's PPO on ``config.num_envs`` envs, with ``meta``."""
    ours = steps_per_sec.measure_row(env, config, timing.repeats, steps_per_sec.PARTS,
                                     timing.warmup_calls, train_phases=("train_step",))
    reference = {}
    if reference_env is not None:  # the same env-only rollout with other (older) env settings
        reference = steps_per_sec.measure_row(reference_env, config, timing.repeats, ("env",),
                                              timing.warmup_calls)
    brax = brax_ppo_sps(env, config, timing.brax_steps_per_epoch)
    row = {
        "env": env_name, "num_envs": config.num_envs, **meta,
        "env_only_sps": ours["env_only_steps_per_s"],
        "rollout_with_model_sps": ours["rollout_with_model_steps_per_s"],
        "train_step_sps": ours["train_step_steps_per_s"],
        **brax,
        **({"env_only_reference_sps": reference["env_only_steps_per_s"]} if reference else {}),
        "episode_length": env.episode_length, "env_batching": ours["env_batching"],
        "compile_s": ours["compile_s"], "train_step_compile": ours["train_step_compile"],
        "repeats": timing.repeats, "warmup_calls": timing.warmup_calls,
    }
    row["train_step_over_brax"] = row["train_step_sps"] / row["brax_ppo_sps"]
    row["train_step_over_env_only"] = row["train_step_sps"] / row["env_only_sps"]
    print(f"{env_name} num_envs={config.num_envs}: env-only {row['env_only_sps']:.0f}, rollout+model "
          f"{row['rollout_with_model_sps']:.0f}, train_step {row['train_step_sps']:.0f}, Brax PPO "
          f"{row['brax_ppo_sps']:.0f} env-steps/s (train_step / Brax {row['train_step_over_brax']:.2f})",
          flush=True)
    return row


def merge(path: Path, rows: list[dict]) -> list[dict]:
    """The rows already in ``path`` with those of the same (env, num_envs, card) replaced."""
    old = json.loads(path.read_text()) if path.exists() else []
    keys = {(r["env"], r["num_envs"], r["card"]) for r in rows}
    return [r for r in old if (r["env"], r["num_envs"], r["card"]) not in keys] + rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.peers", description=__doc__.splitlines()[0])
    p.add_argument("--env", default="findbox", choices=envs.names())
    p.add_argument("--preset", default="auto", choices=presets.PRESET_NAMES)
    p.add_argument("--num-envs", type=int, nargs="+", help="default: the preset's num_envs")
    p.add_argument("--quick", action="store_true", help="one timed call per part (a CPU smoke size)")
    p.add_argument("--env-overrides", default="{}", help="JSON of env field overrides")
    p.add_argument("--reference-env-overrides",
                   help="JSON of env field overrides for one more env-only figure "
                        "(env_only_reference_sps), e.g. the physics settings before a change")
    p.add_argument("--out", default=str(common.RESULTS), help="folder of peers_<card>.json")
    p.add_argument("--code", help="code version to record (default: benchmarks.common.code_version())")
    args = p.parse_args(argv)
    env_overrides = steps_per_sec.json_arg(p, "--env-overrides", args.env_overrides)
    _, base, env = steps_per_sec.setup(args.env, args.preset, env_overrides=env_overrides)
    reference_env = None
    if args.reference_env_overrides is not None:
        reference = steps_per_sec.json_arg(p, "--reference-env-overrides", args.reference_env_overrides)
        reference_env = steps_per_sec.setup(args.env, args.preset, env_overrides=reference)[2]
    sizes = args.num_envs or [base.num_envs]
    if any(n <= 0 for n in sizes):
        p.error("--num-envs must be positive")
    timing = QUICK if args.quick else Timing()
    meta = common.metadata()
    if args.code:
        meta["code"] = args.code
    path = Path(args.out) / f"peers_{common.card_slug()}.json"
    rows: list[dict] = []
    for n in sizes:
        rows.append(peer_row(args.env, env, steps_per_sec.sized(base, n), timing, meta, reference_env))
        common.write_json(path, merge(path, rows[-1:]))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
