"""A run's evaluation episodes again: its policy restored, through the functions that made
summary.json (``experiments.train.summary``), and whether the replay matches it."""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

import envs
from experiments.run_dir import TrainedRun, load_policy
from experiments.train.summary import evaluation_collect, evaluation_env, evaluation_key

if TYPE_CHECKING:
    from domcur_jax.collect import Rollout


def replay(run: TrainedRun, env_name: str, env_overrides: dict, seed: int, eval_episodes: int,
           eval_steps: int | None, record: Callable | None = None) -> Rollout:
    """The run's evaluation rollout again (its policy restored): ``eval_episodes`` episodes of
    ``eval_steps`` steps from seed ``seed``'s evaluation key; ``record`` as in make_collect."""
    if run.ts is None:
        load_policy(run, env_name, env_overrides)
    env = evaluation_env(envs.make(env_name, **env_overrides), eval_steps)
    collect = evaluation_collect(env, run.config, eval_episodes, record=record)
    return collect(run.ts, evaluation_key(seed))


def summary_mismatches(rollout: Rollout, summary: dict) -> list[str]:
    """What of summary.json the replayed rollout does not reproduce (xi of the figure's episodes,
    the mean r_cur per step); [] when it matches."""
    problems = []
    xi_key = next((k for k in summary if k.startswith("eval_xi_first")), None)
    if xi_key is not None:
        expected = np.asarray(summary[xi_key], np.float64)
        got = np.asarray(rollout.xi[: len(expected)], np.float64)
        if got.shape != expected.shape or not np.allclose(got, expected, rtol=1e-6, atol=1e-7):
            problems.append(f"xi of the first episodes {got.round(4).tolist()} != {expected.round(4).tolist()}")
    r_cur = float(np.mean(np.asarray(rollout.eps_pre - rollout.eps_post)))
    if "eval_mean_r_cur_per_step" in summary and not np.isclose(
            r_cur, summary["eval_mean_r_cur_per_step"], rtol=1e-3, atol=1e-7):
        problems.append(f"mean r_cur per step {r_cur:.6g} != {summary['eval_mean_r_cur_per_step']:.6g}")
    return problems


def report_replay(rollout: Rollout, run_dir: Path) -> None:
    """Say whether the replay reproduces ``run_dir``'s summary.json."""
    path = run_dir / "summary.json"
    if not path.is_file():
        print(f"[domcur-jax] {path} is missing (the run was not evaluated): nothing to compare the replay with")
        return
    problems = summary_mismatches(rollout, json.loads(path.read_text()))
    if problems:
        print(f"[domcur-jax] warning: the replay differs from {path}: {'; '.join(problems)}")
    else:
        print(f"[domcur-jax] replayed the evaluation of {path} (same xi and mean r_cur)")
