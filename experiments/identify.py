"""Identify xi from recorded trajectories with the paper's real-world protocol (paper §IV-C,
"Real-world xi identification").

    python -m experiments.identify --data FILE.npz [--out DIR] [--seed N] [--steps K]
                                   [--split {group,episode}]

FILE.npz holds recorded episodes in the layout of ``domcur_jax.evaluation.dataset``
(``obs``, ``actions``, ``xi``; optional ``weights`` and ``sequence_group``). The protocol:

- per-episode weights correct for unequal rollouts per xi setting: with ``sequence_group``
  each episode weighs 1 / (episodes in its group), normalised to mean 1 (every setting counts
  the same; any ``weights`` in the file are then ignored, and the run says so); without it
  the file's ``weights``, else equal weights. The weights enter the training loss and the
  reported (weighted mean) errors;
- a 60/40 train/held-out split; with groups, whole groups are held out (``--split group``,
  the default then), so the held-out errors are for xi settings never seen in training;
  ``--split episode`` splits episodes instead (the paper's "60% of the trajectories");
- heavy regularisation: weight decay 1e-5 (AdamW), Gaussian noise of std 1e-2 on the
  normalised inputs while training;
- the smaller network. The paper's "two hidden layers with the size of 16" is mapped onto
  the 3 FC -> LSTM -> 3 FC identification network by making every FC layer 16 wide: three
  FC(16)-ReLU layers, the LSTM (hidden 8, unchanged), then FC(16)-ReLU, FC(16)-ReLU and the
  linear readout (each 3-layer block has two hidden layers of 16 between its input and its
  output).

Writes into DIR (default: FILE_identify/ beside the data): ``identify.json`` (the config,
the split, the weights used, the held-out and training error-vs-t curves, errors after
1/10/50/100/200 samples, the final error, the error of always guessing the mean xi) and
``xi_error_vs_t.png``. Bad input gets one ``error:`` line and exit code 2, before anything is
written; DIR is created only once training has finished.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from domcur_jax import compilation_cache
from domcur_jax.evaluation import sequence_models as sm
from domcur_jax.evaluation.dataset import TransitionDataset, group_weights, load_npz, split
from domcur_jax.evaluation.sequence_models import IdentifierConfig, error_after
from experiments.cli import (ArgumentParser, UsageError, new_output_dir, non_negative_int, one_line, positive_int,
                             run_main)
from experiments.plots import plt  # pyplot on the Agg backend

TRAIN_FRACTION = 0.6
REPORT_AFTER = (1, 10, 50, 100, 200)  # samples; those <= T are reported


def real_world_config(steps: int, seed: int) -> IdentifierConfig:
    """The paper's real-world identification set-up (see the module docstring)."""
    return IdentifierConfig(
        pre_hidden=(16, 16, 16), lstm_size=8, post_hidden=(16, 16),
        weight_decay=1e-5, input_noise=1e-2, steps=steps, seed=seed,
    )


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="python -m experiments.identify",
        description="Train the xi identification network on recorded trajectories (paper's real-world protocol) "
                    "and report its held-out error after every transition.",
    )
    p.add_argument("--data", required=True, metavar="FILE.npz",
                   help="recorded episodes: arrays obs (N,T+1,obs), actions (N,T,act), xi (N,xi) "
                        "[, weights (N,)] [, sequence_group (N,) integer ids]")
    p.add_argument("--out", metavar="DIR", help="new (or empty) output directory (default: FILE_identify/ beside the data)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the split and the training (default 0)")
    p.add_argument("--steps", type=positive_int, default=3000, help="training updates (default 3000)")
    p.add_argument("--split", choices=("group", "episode"),
                   help="hold out whole sequence groups or single episodes (default: group if the file has "
                        "sequence_group, else episode)")
    return p


@dataclasses.dataclass
class IdentifyPlan:
    """The recorded episodes, their split and the identifier to train on them."""

    data: Path
    out: Path
    seed: int
    split: str  # "group" or "episode"
    weights_source: str  # what episode_weights took the weights from
    notes: list[str]
    dataset: TransitionDataset
    train: TransitionDataset
    held_out: TransitionDataset
    config: IdentifierConfig


def episode_weights(ds: TransitionDataset) -> tuple[np.ndarray, str]:
    """(weights (N,), where they came from): sequence_group, else the file's weights, else equal."""
    if ds.group is not None:
        return group_weights(ds.group), "sequence_group"
    if np.any(np.asarray(ds.weights) != 1.0):
        return np.asarray(ds.weights, np.float32), "weights"
    return np.ones(ds.num_episodes, np.float32), "equal"


def plan_from_args(args: argparse.Namespace) -> IdentifyPlan:
    """Validate everything, load the data and split it; raises UsageError, writes nothing."""
    data = Path(args.data)
    if not data.is_file():
        raise UsageError(f"--data {data}: no such file")
    out = new_output_dir(Path(args.out) if args.out else data.with_name(data.stem + "_identify"))
    try:
        ds = load_npz(data)
    except ValueError as error:
        raise UsageError(one_line(error)) from None
    mode = args.split or ("group" if ds.group is not None else "episode")
    if mode == "group" and ds.group is None:
        raise UsageError(f"--split group needs a sequence_group array in {data}; it has none (use --split episode)")
    notes = []
    weights, source = episode_weights(ds)
    if source == "sequence_group" and np.any(np.asarray(ds.weights) != 1.0):
        notes.append("the file's weights are ignored: sequence_group weights correct for unequal rollouts per group")
    ds = ds.replace(weights=weights)
    try:
        train, held_out = split(ds, TRAIN_FRACTION, jax.random.PRNGKey(args.seed), by_group=mode == "group")
    except ValueError as error:
        raise UsageError(one_line(error)) from None
    return IdentifyPlan(data=data, out=out, seed=args.seed, split=mode, weights_source=source, notes=notes,
                dataset=ds, train=train, held_out=held_out, config=real_world_config(args.steps, args.seed))


def _curve_record(curve) -> dict:
    return {
        "error_vs_t": [round(float(e), 6) for e in curve],
        "final_error": float(curve[-1]),
        "error_after": {str(n): error_after(curve, n) for n in REPORT_AFTER if n <= len(curve)},
    }


def _plot(held_out, train, baseline: float, path: Path, title: str) -> None:
    t = np.arange(1, len(held_out) + 1)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(t, held_out, label="held-out", lw=1.5)
    ax.plot(t, train, "--", label="train", lw=1.0, alpha=0.8)
    ax.axhline(baseline, color="grey", ls=":", label="guess the training mean")
    ax.set_xlabel("transitions seen")
    ax.set_ylabel("mean ||xi_hat - xi||")
    ax.set_ylim(bottom=0)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def execute(plan: IdentifyPlan) -> dict:
    """Train on the train split, evaluate both splits, write identify.json and the figure."""
    compilation_cache.enable()
    ds, train, held_out = plan.dataset, plan.train, plan.held_out
    groups = None if ds.group is None else int(np.unique(ds.group).size)
    print(f"[domcur-jax] identify: {ds.num_episodes} episodes of {ds.episode_length} steps"
          f"{f' in {groups} groups' if groups else ''}; split by {plan.split}: {train.num_episodes} train / "
          f"{held_out.num_episodes} held-out episodes; weights: {plan.weights_source}; steps={plan.config.steps} "
          f"seed={plan.seed} backend={jax.default_backend()}")
    for note in plan.notes:
        print(f"[domcur-jax] note: {note}")
    t0 = time.time()
    trained = sm.train_identifier(train, plan.config, progress=True)
    seconds = time.time() - t0
    held_curve = sm.identification_error(trained, held_out)
    train_curve = sm.identification_error(trained, train)
    baseline = sm.mean_prediction_error(train, held_out)
    record = {
        "data": str(plan.data), "seed": plan.seed,
        "episodes": ds.num_episodes, "episode_length": ds.episode_length, "xi_size": ds.xi_size,
        "groups": groups, "weights": plan.weights_source, "notes": plan.notes,
        "split": {
            "by": plan.split, "train_fraction": TRAIN_FRACTION,
            "train_episodes": train.num_episodes, "held_out_episodes": held_out.num_episodes,
            "train_groups": None if train.group is None else np.unique(train.group).tolist(),
            "held_out_groups": None if held_out.group is None else np.unique(held_out.group).tolist(),
        },
        "config": dataclasses.asdict(plan.config),
        "network": "3x FC(16)-ReLU -> LSTM(8) -> FC(16)-ReLU, FC(16)-ReLU, linear FC(xi_size)",
        "held_out": {**_curve_record(held_curve), "mean_prediction_error": baseline},
        "train": _curve_record(train_curve),
        "final_train_loss": float(np.mean(trained.losses[-min(50, len(trained.losses)):])),
        # the update whose parameters were kept (lowest loss on 10 % of the train split)
        "best_step": trained.validation.best_step,
        "train_seconds": round(seconds, 1),
        "backend": jax.default_backend(), "jax_version": jax.__version__,
    }
    plan.out.mkdir(parents=True, exist_ok=True)
    _plot(held_curve, train_curve, baseline, plan.out / "xi_error_vs_t.png",
          title=f"xi identification: {plan.data.name} (held-out by {plan.split})")
    (plan.out / "identify.json").write_text(json.dumps(record, indent=2))
    print(f"[domcur-jax] held-out error: first {held_curve[0]:.4g}, final {held_curve[-1]:.4g} "
          f"(guessing the mean: {baseline:.4g}); wrote {plan.out}")
    return record


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), plan_from_args, execute, argv)


if __name__ == "__main__":
    sys.exit(main())
