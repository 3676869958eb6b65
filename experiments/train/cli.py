"""Train a domain-curious (or baseline) exploration policy and evaluate it.

    python -m experiments.run --env spots [--method domain_curiosity] [--preset auto]
                              [--seed 0 | --seeds 0 1 2 3] [--out DIR] [--resume DIR]
    python -m experiments.run --env scene --scene FILE.toml ...   (your own MJCF: docs/scene.md)
    python -m experiments.run ... --deterministic   (XLA's deterministic GPU operations: docs/usage.md)

Writes into the run directory: config.json, metrics.jsonl (one line per iteration),
TensorBoard events (tb/), orbax checkpoints of the whole TrainState (checkpoints/), a
lean policy export (policy/: the final state without the model's replay buffer, what
``experiments.evaluate --runs`` needs), summary.json, a figure of evaluation episodes and
learning_curves.png (from metrics.jsonl). ``--seeds`` trains the
seeds as one vmapped train_step (one compile) into one such run directory per seed
(``DIR/seed<s>``), with seeds.json and an aggregate summary.json in ``DIR``.

``--resume DIR`` continues from the newest intact checkpoint with the settings config.json
recorded (only ``--iterations`` may change, to extend the run); metrics.jsonl and
TensorBoard are cut back to that checkpoint, so every iteration is logged once. A finished
run is left as it is. SIGINT / SIGTERM finish the current iteration, checkpoint it and
exit with 130 (a second one exits at once). Bad input gets one ``error:`` line and exit
code 2, before anything is written.
"""
from __future__ import annotations

import argparse
import sys

import envs
from domcur_jax import distributed
from domcur_jax.checkpoint import CheckpointError  # a mismatched checkpoint: one clear line (main)
from domcur_jax.config import METHODS
from experiments import collectors
from experiments.cli import (DETERMINISTIC_HELP, USAGE_ERROR, ArgumentParser, UsageError, non_negative_int,
                             positive_int, run_main)
from experiments.configs.presets import PRESET_NAMES
from experiments.train.loop import execute
from experiments.train.plan import DEFAULTS, plan_from_args


def _help_epilog() -> str:
    lines = [f"environments: {', '.join(envs.names())}", f"methods: {', '.join(METHODS)}",
             "collectors of `python -m experiments.evaluate --collectors`:"]
    lines += [f"  {env}: {', '.join(collectors.names(env))}" for env in sorted(collectors.REGISTRY)]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="python -m experiments.run",
        description="Train an exploration policy with domain curiosity (or a baseline) and evaluate it.",
        epilog=_help_epilog(), formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--env", help=f"environment: one of {', '.join(envs.names())}; required unless --resume")
    p.add_argument("--scene", metavar="TOML", help="the scene file of --env scene (docs/scene.md)")
    p.add_argument("--method",
                   help=f"reward / collector: one of {', '.join(METHODS)} (default: {DEFAULTS['method']})")
    p.add_argument("--preset",
                   help=f"settings and size of the run: one of {', '.join(PRESET_NAMES)}; auto (the default) = cpu "
                        "on a CPU, gpu otherwise; paper = the paper's stated settings, sized like auto")
    p.add_argument("--seed", type=int, help="random seed (default 0)")
    p.add_argument("--seeds", type=int, nargs="+", metavar="S",
                   help="several seeds trained together in one vmapped train_step, one run directory each "
                        "(DIR/seed<s>) and an aggregate summary in DIR; excludes --seed")
    p.add_argument("--out", help="new run directory (default runs/<env>-<method>-seed<N>-<time>)")
    p.add_argument("--resume", metavar="DIR", help="continue the run (or --seeds directory) in DIR from its latest checkpoint")
    p.add_argument("--iterations", type=positive_int, help="train_step calls (default: the preset's)")
    p.add_argument("--num-envs", type=positive_int, help="parallel episodes per iteration (default: the preset's)")
    p.add_argument("--eval-episodes", type=positive_int, help="fresh evaluation episodes (default 100)")
    p.add_argument("--eval-steps", type=positive_int, help="steps per evaluation episode (default: the training length)")
    p.add_argument("--devices", type=positive_int, metavar="N",
                   help="split the parallel episodes and the model buffer over the first N devices (default: "
                        "all visible, of every host of a multi-host run; docs/usage.md, 'Several devices and hosts')")
    p.add_argument("--checkpoint-every", type=non_negative_int,
                   help="iterations between full checkpoints (default 100); 0 = none, only the final lean "
                        "policy export (policy/): small enough to copy, enough for experiments.evaluate, "
                        "but the run cannot be resumed")
    p.add_argument("--deterministic", action="store_true",
                   help=f"{DETERMINISTIC_HELP}; config.json records it, and --resume keeps the recorded setting")
    return p


def main(argv: list[str] | None = None) -> int:
    try:  # before anything touches a device
        joined = distributed.initialize()
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return USAGE_ERROR
    if joined:
        print(f"[domcur-jax] multi-host run: {joined}")
    return run_main(build_parser(), plan_from_args, execute, argv, interruptible=True,
                    execute_errors=(CheckpointError, UsageError))
