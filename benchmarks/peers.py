"""Brax's own PPO trainer on our environments, beside our env-only, rollout+model and
train_step figures, all measured in one process (so the ratios compare on one card).

    python -m benchmarks.peers --env findbox [--num-envs 2048] [--preset auto] [--quick]
                               [--out benchmarks/results] [--code SHA]

For each num_envs: ``steps_per_sec.measure_row`` times our three parts (train_step in its
PPO phase), then ``brax.training.agents.ppo.train`` trains on ``envs.brax_adapter.BraxEnv``
of the same env (same preset env overrides, num_envs and episode length) in two settings
(``BRAX_SETTINGS``): ``episode_unroll``, one unroll of episode_length steps per env per
training step in our minibatches (the work per update of our train_step), and
``unroll_10``, Brax's usual 10-step unrolls, episode_length / 10 times as many per
minibatch (``batch_size``), so that a minibatch holds as many transitions and Brax makes the
same PPO gradient steps per million env steps. Both use our epochs, learning rate, discount, GAE
lambda, clip, entropy coefficient, gradient clip, hidden sizes and observation
normalisation. Brax's SPS is its own ``training/sps`` of the second training epoch (the
first compiles); evaluations are off. Rows are merged (by env, num_envs, card) into
``<out>/peers_<card>.json``, written after each row, as a list of
{"env", "num_envs", ``benchmarks.common.metadata()`` (card, date, code, ...), "env_only_sps",
"rollout_with_model_sps", "train_step_sps", "brax_ppo_sps", "train_step_over_brax", ...}:
the ``brax_*`` keys and the ratio are those of the faster Brax setting (``brax_setting``);
``brax_settings`` holds each setting's figures, arguments and ratio. Gradient work per
million env steps is recorded for both sides: PPO steps for Brax and ours
(``ppo_grad_steps_per_million``), model steps for ours (``model_grad_steps_per_million``,
the PPO phase; ``model_warmup_grad_steps_per_million`` in the model-only warm-up).
``--quick`` is a CPU smoke size: one timed call per part and one Brax training step per
epoch. ``--reference-env-overrides`` adds the env-only figure of other env settings
(``env_only_reference_sps``) from the same process.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import sys
import time
from pathlib import Path

import envs
from benchmarks import common, steps_per_sec
from domcur_jax.config import TrainConfig, model_schedule
from envs.brax_adapter import BraxEnv, install_jax_compat
from experiments import cli
from experiments.configs import presets

MILLION = 1_000_000


@dataclasses.dataclass(frozen=True)
class Timing:
    """How long each side is timed: our parts' calls, Brax's training steps per epoch."""

    repeats: int = 3
    warmup_calls: int = 1
    brax_steps_per_epoch: int = 2


QUICK = Timing(repeats=1, warmup_calls=0, brax_steps_per_epoch=1)


@dataclasses.dataclass(frozen=True)
class BraxSetting:
    """One way of running Brax's PPO: its unroll length (None: the episode length)."""

    name: str
    unroll_length: int | None


BRAX_SETTINGS = (BraxSetting("episode_unroll", None), BraxSetting("unroll_10", 10))


def brax_ppo_grad_steps_per_million(kwargs: dict) -> float:
    """PPO gradient steps per million env steps of ``ppo.train(**kwargs)``: each training step
    collects batch_size * unroll_length * num_minibatches * action_repeat env steps and makes
    num_updates_per_batch passes of num_minibatches SGD steps over them (brax's ppo/train.py)."""
    env_steps = kwargs["batch_size"] * kwargs["unroll_length"] * kwargs["num_minibatches"] \
        * kwargs.get("action_repeat", 1)
    return MILLION * kwargs["num_updates_per_batch"] * kwargs["num_minibatches"] / env_steps


def ours_grad_steps_per_million(config: TrainConfig, episode_length: int) -> dict:
    """Our train_step's gradient steps per million env steps: one iteration collects
    num_envs * episode_length steps and makes ppo.epochs * ppo.minibatches PPO steps and
    model_epochs (model_warmup_epochs in the warm-up) passes of ``model_schedule`` steps."""
    per_iteration = config.num_envs * episode_length
    model_steps = model_schedule(config).steps_per_pass
    warmup_epochs = config.model_warmup_epochs or config.model_epochs
    return {
        "ppo_grad_steps_per_million": MILLION * config.ppo.epochs * config.ppo.minibatches / per_iteration,
        "model_grad_steps_per_million": MILLION * config.model_epochs * model_steps / per_iteration,
        "model_warmup_grad_steps_per_million": MILLION * warmup_epochs * model_steps / per_iteration,
        "model_batch_pairs": model_schedule(config).batch_pairs,
    }


def brax_ppo_kwargs(env, config: TrainConfig, steps_per_epoch: int, unroll_length: int | None = None) -> dict:
    """``ppo.train`` arguments for 2 training epochs with our PPO's gradient steps per env step.

    Every training step collects num_envs * episode_length env steps, as one iteration of ours
    does, in unrolls of ``unroll_length`` (None: the episode length), and makes ppo.epochs passes
    of ppo.minibatches SGD steps: each minibatch holds num_envs * episode_length / minibatches
    transitions, as ours does."""
    ppo = config.ppo
    n, length = config.num_envs, env.episode_length
    unroll = length if unroll_length is None else unroll_length
    if length % unroll:
        raise ValueError(f"episode_length {length} must be a multiple of unroll_length {unroll}")
    unrolls_per_env = length // unroll
    if (n * unrolls_per_env) % ppo.minibatches:
        raise ValueError(f"num_envs * episode_length / unroll_length = {n * unrolls_per_env} must be "
                         f"divisible by ppo.minibatches {ppo.minibatches}")
    from brax.training.agents.ppo import networks

    per_training_step = n * length
    return dict(
        num_timesteps=2 * steps_per_epoch * per_training_step,
        num_evals=3,  # the initial "eval" (skipped) + 2 training epochs
        run_evals=False,
        num_eval_envs=8,  # the evaluator is built (its reset compiled) even when not run
        num_envs=n,
        episode_length=length,
        unroll_length=unroll,
        batch_size=n * unrolls_per_env // ppo.minibatches,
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


def brax_ppo_sps(env, config: TrainConfig, steps_per_epoch: int, unroll_length: int | None = None) -> dict:
    """Brax's PPO on ``BraxEnv(env)``: SPS of the second epoch, wall time of the first."""
    from brax.training.agents.ppo import train as ppo_train

    install_jax_compat()
    kwargs = brax_ppo_kwargs(env, config, steps_per_epoch, unroll_length)
    epochs: list[dict] = []
    t0 = time.perf_counter()
    ppo_train.train(BraxEnv(env), progress_fn=lambda step, m: epochs.append({"step": int(step), **m}), **kwargs)
    total_s = time.perf_counter() - t0
    if len(epochs) != 2:
        raise RuntimeError(f"expected 2 Brax training epochs, got {len(epochs)}")
    return {
        "brax_ppo_sps": float(epochs[1]["training/sps"]),
        "brax_first_epoch_s": float(epochs[0]["training/walltime"]),
        "brax_total_s": round(total_s, 1),
        "brax_env_steps": epochs[1]["step"],
        "brax_unroll_length": kwargs["unroll_length"],
        "brax_batch_size": kwargs["batch_size"],
        "brax_num_minibatches": kwargs["num_minibatches"],
        "brax_num_updates_per_batch": kwargs["num_updates_per_batch"],
        "brax_ppo_grad_steps_per_million": brax_ppo_grad_steps_per_million(kwargs),
    }


def with_brax(row: dict, brax: dict[str, dict]) -> dict:
    """``row`` with every Brax setting's figures and ratio, the faster one's at the top level."""
    settings = {name: {**figures, "train_step_over_brax": row["train_step_sps"] / figures["brax_ppo_sps"]}
                for name, figures in brax.items()}
    faster = max(settings, key=lambda name: settings[name]["brax_ppo_sps"])
    return {**row, **settings[faster], "brax_setting": faster, "brax_settings": settings}


def peer_row(env_name: str, env, config: TrainConfig, timing: Timing, meta: dict,
             reference_env=None) -> dict:
    """One row: our three parts and Brax's PPO in every ``BRAX_SETTINGS`` on ``config.num_envs``
    envs, with ``meta``."""
    ours = steps_per_sec.measure_row(env, config, timing.repeats, steps_per_sec.PARTS,
                                     timing.warmup_calls, train_phases=("train_step",))
    reference = {}
    if reference_env is not None:  # the same env-only rollout with other (older) env settings
        reference = steps_per_sec.measure_row(reference_env, config, timing.repeats, ("env",),
                                              timing.warmup_calls)
    brax = {s.name: brax_ppo_sps(env, config, timing.brax_steps_per_epoch, s.unroll_length) for s in BRAX_SETTINGS}
    row = {
        "env": env_name, "num_envs": config.num_envs, **meta,
        "env_only_sps": ours["env_only_steps_per_s"],
        "rollout_with_model_sps": ours["rollout_with_model_steps_per_s"],
        "train_step_sps": ours["train_step_steps_per_s"],
        **({"env_only_reference_sps": reference["env_only_steps_per_s"]} if reference else {}),
        **ours_grad_steps_per_million(config, env.episode_length),
        "episode_length": env.episode_length, "env_batching": ours["env_batching"],
        "compile_s": ours["compile_s"], "train_step_compile": ours["train_step_compile"],
        "repeats": timing.repeats, "warmup_calls": timing.warmup_calls,
    }
    row = with_brax(row, brax)
    row["train_step_over_env_only"] = row["train_step_sps"] / row["env_only_sps"]
    each = ", ".join(f"{name} {s['brax_ppo_sps']:.0f}" for name, s in row["brax_settings"].items())
    print(f"{env_name} num_envs={config.num_envs}: env-only {row['env_only_sps']:.0f}, rollout+model "
          f"{row['rollout_with_model_sps']:.0f}, train_step {row['train_step_sps']:.0f}, Brax PPO {each} "
          f"env-steps/s (train_step / Brax {row['brax_setting']} {row['train_step_over_brax']:.2f}); PPO grad "
          f"steps per M env steps {row['ppo_grad_steps_per_million']:.1f}, model {row['model_grad_steps_per_million']:.1f}",
          flush=True)
    return row


def merge(path: Path, rows: list[dict]) -> list[dict]:
    """The rows already in ``path`` with those of the same (env, num_envs, card) replaced."""
    old = json.loads(path.read_text()) if path.exists() else []
    keys = {(r["env"], r["num_envs"], r["card"]) for r in rows}
    return [r for r in old if (r["env"], r["num_envs"], r["card"]) not in keys] + rows


def main(argv=None) -> int:
    p = cli.ArgumentParser(prog="python -m benchmarks.peers", description=__doc__.splitlines()[0])
    p.add_argument("--env", default="findbox", choices=envs.names())
    p.add_argument("--preset", default="auto", choices=presets.PRESET_NAMES)
    p.add_argument("--num-envs", type=cli.positive_int, nargs="+", help="default: the preset's num_envs")
    p.add_argument("--quick", action="store_true", help="one timed call per part (a CPU smoke size)")
    p.add_argument("--env-overrides", default="{}", help="JSON of env field overrides")
    p.add_argument("--reference-env-overrides",
                   help="JSON of env field overrides for one more env-only figure "
                        "(env_only_reference_sps), e.g. the physics settings before a change")
    p.add_argument("--out", default=str(common.RESULTS), help="folder of peers_<card>.json")
    p.add_argument("--code", help="code version to record (default: benchmarks.common.code_version())")
    args = p.parse_args(argv)
    cli.prepare_backend(args.env)
    env_overrides = steps_per_sec.json_arg(p, "--env-overrides", args.env_overrides)
    _, base, env = steps_per_sec.setup(args.env, args.preset, env_overrides=env_overrides)
    reference_env = None
    if args.reference_env_overrides is not None:
        reference = steps_per_sec.json_arg(p, "--reference-env-overrides", args.reference_env_overrides)
        reference_env = steps_per_sec.setup(args.env, args.preset, env_overrides=reference)[2]
    sizes = args.num_envs or [base.num_envs]
    configs = []
    for n in sizes:
        try:
            configs.append(steps_per_sec.sized(base, n))
            for setting in BRAX_SETTINGS:
                brax_ppo_kwargs(env, configs[-1], 1, setting.unroll_length)
        except ValueError as e:
            p.error(f"--num-envs {n}: {e}")
    timing = QUICK if args.quick else Timing()
    meta = common.metadata()
    if args.code:
        meta["code"] = args.code
    path = Path(args.out) / f"peers_{common.card_slug()}.json"
    rows: list[dict] = []
    for config in configs:
        rows.append(peer_row(args.env, env, config, timing, meta, reference_env))
        common.write_json(path, merge(path, rows[-1:]))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
