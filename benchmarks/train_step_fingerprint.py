"""Fingerprints of what a run computes: the sha256 of the StableHLO that ``init_fn``,
``train_step`` and the evaluation ``collect`` (100 episodes, as ``experiments.run``'s
summary) lower to, for each environment's preset.

    python -m benchmarks.train_step_fingerprint [--envs spots findbox fetchslide] [--preset cpu]

Lowering traces but does not compile, so this takes seconds. The same fingerprints before
and after a refactor mean the same programs go to XLA, so (with the same JAX, XLA flags and
machine) the runs' results are bit-identical; a changed one says which function's
computation changed (docs/architecture.md, "Checking a refactor").
"""
from __future__ import annotations

import argparse
import hashlib
import json
import re

import jax

import envs
from domcur_jax.collect import make_collect
from domcur_jax.train import make_train
from experiments.configs import presets

EVAL_EPISODES = 100  # experiments.run's default --eval-episodes


def fingerprints(env_name: str, preset_name: str) -> dict[str, str]:
    """{function: sha256 prefix of its lowered StableHLO} of ``env_name``'s preset."""
    preset = presets.get(env_name, preset_name)
    env = envs.make(env_name, **preset.env_overrides)
    init, step = make_train(env, preset.train)
    key = jax.random.PRNGKey(0)
    ts = jax.eval_shape(init, key)
    collect = jax.jit(make_collect(env, preset.train, EVAL_EPISODES))
    lowered = {"init_fn": init.lower(key), "train_step": step.lower(ts), "evaluation_collect": collect.lower(ts, key)}
    return {name: digest(low.as_text()) for name, low in lowered.items()}


def digest(stablehlo: str) -> str:
    """sha256 prefix of a lowered module's text, without the module's name (the Python
    function's name, which says nothing of what it computes)."""
    return hashlib.sha256(re.sub(r"^module @\S+", "module", stablehlo, count=1).encode()).hexdigest()[:16]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.train_step_fingerprint", description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=list(presets.environments()), choices=presets.environments())
    p.add_argument("--preset", default="cpu", choices=presets.PRESET_NAMES)
    args = p.parse_args(argv)
    print(json.dumps({name: fingerprints(name, args.preset) for name in args.envs}, indent=1))


if __name__ == "__main__":
    main()
