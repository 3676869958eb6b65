"""One seed of the evaluation: fresh data from every collector, then, per collector and from
scratch, the xi identifier (Table I), the context next-state model (Table II: adapt on the
collector's episode, predict the reference collector's transitions drawn in that episode's
domain; ``domcur_jax.evaluation.table2``) and, on spots, the exact Bayes posterior.
"""
from __future__ import annotations

import contextlib
import dataclasses
import time
from pathlib import Path
from typing import Any, Mapping

import jax
import numpy as np

from domcur_jax import batching
from domcur_jax.evaluation import bayes_spots, spots_table2, table2
from domcur_jax.evaluation import context_prediction as cp
from domcur_jax.evaluation import sequence_models as sm
from domcur_jax.evaluation.collectors import IndependentTransitions, default_batch_size, rollout_view, truncate
from domcur_jax.evaluation.dataset import split
from experiments import plots
from experiments.collectors import POLICY_METHODS, Collect, Sources
from experiments.evaluate.settings import TRAIN_FRACTION, Protocol

# Per collector, one value per seed, in results.json's order.
METRICS = ("xi_error_after", "mean_guess_error", "xi_error_vs_t", "next_state_error_after",
           "next_state_error_vs_t", "bayes_loglik", "bayes_loglik_episode_std", "final_identifier_loss",
           "identifier_best_step", "next_state_best_step", "identifier_updates_run",
           "next_state_updates_run", "identifier_validation", "next_state_validation", "next_state_curve_lengths",
           "next_state_error_by_dim", "next_state_error_by_region", "next_state_floor_after",
           "next_state_floor_vs_t", "next_state_floor_by_region")
PHASES = ("collect_s", "bayes_s", "identifier_s", "next_state_s")


@dataclasses.dataclass(frozen=True)
class SeedResult:
    per_collector: dict[str, dict[str, Any]]  # collector -> metric -> this seed's value
    seconds: dict[str, float]  # wall time per phase (PHASES)


def tasks_per_seed(protocol: Protocol) -> int:
    """Progress steps of one seed: collect, identifier and next-state model per collector, Bayes once."""
    return 3 * len(protocol.collectors) + (1 if protocol.bayes_ns else 0)


def collector_key(seed: int, index: int):
    """The key of the ``index``-th collector's episodes at ``seed`` (its place in the table order)."""
    return jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), 7), index)


def split_episodes(seed: int, index: int, data, sequence_steps: int):
    """(train, held) of the ``index``-th collector's episodes at ``seed``, each cut to ``sequence_steps``."""
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 1000 + index)
    return split(truncate(data, sequence_steps), TRAIN_FRACTION, key)


def bayes_log_likelihoods(env: Any, data, ns, chunk: int = 512):
    """(N, len(ns)) log p(xi_true | first n transitions) (``bayes_spots``), in chunks of episodes
    (bounded memory); IndependentTransitions: n transitions are their 2n observations."""
    if isinstance(data, IndependentTransitions):
        obs, counts = data.observations(), [2 * n - 1 for n in ns]  # obs[0 .. 2n-1]
    else:
        obs, counts = np.asarray(data.obs), list(ns)  # obs[0 .. n]
    xi, n = np.asarray(data.xi), obs.shape[0]
    chunk = min(chunk, n)
    pad = -n % chunk
    obs = np.concatenate([obs, np.repeat(obs[-1:], pad, axis=0)]) if pad else obs
    xi = np.concatenate([xi, np.repeat(xi[-1:], pad, axis=0)]) if pad else xi
    parts = [np.asarray(bayes_spots.log_likelihoods(env, obs[i:i + chunk], xi[i:i + chunk], counts))
             for i in range(0, obs.shape[0], chunk)]
    return np.concatenate(parts)[:n]


def trajectory_figure(env_name: str, env: Any, label: str, data, info, path: Path) -> None:
    """The first episodes (or 300 independent transitions) of one collector."""
    count = min(5, data.num_episodes)
    if isinstance(data, IndependentTransitions):
        plots.spots_transitions(env, data.obs[:4], data.next_obs[:4], path, count=300,
                                title=f"{label}: 300 independent transitions")
        return
    view = rollout_view(data.take(range(count)), {k: v[:count] for k, v in info.items()})
    title = f"{label}: {count} episodes"
    if env_name == "spots":
        plots.spots_trajectories(env, view, path, title=title)
    elif env_name == "fetchslide":
        plots.fetchslide_puck_paths(env, view, path, title=title)
    elif env_name == "scene":
        plots.scene_observations(env, view, path, title=f"{env.scene.name}, {title}")
    else:
        if "box_contact_force" not in view.info:
            view.info["box_contact_force"] = 0 * view.obs[1:, :, 0]
        plots.findbox_ee_paths(env, view, path, title=f"{title} (x: first box contact)")


def validation_curve(validation) -> dict[str, list]:
    """A model's validation checks as JSON lists: updates done and the loss at each."""
    return {"steps": [int(x) for x in np.asarray(validation.steps)],
            "losses": [float(x) for x in np.asarray(validation.losses)]}


def model_configs(s, seed: int):
    """(IdentifierConfig, NextStateConfig) of one seed's evaluators from the ``EvalSettings``."""
    stopping = dict(eval_every=s.eval_every, min_rel_improvement=s.min_rel_improvement, lr_decays=s.lr_decays,
                    lr_decay_factor=s.lr_decay_factor)
    identifier = sm.IdentifierConfig(steps=s.identifier_steps, batch_size=s.identifier_batch_size or s.batch_size,
                                     seed=seed, learning_rate=s.identifier_lr, input_noise=s.identifier_noise,
                                     patience=s.identifier_patience, **stopping)
    next_state = sm.NextStateConfig(steps=s.next_state_steps, batch_size=s.batch_size, seed=seed,
                                    learning_rate=s.next_state_lr, patience=s.next_state_patience,
                                    **s.next_state_sizes(), **stopping)
    return identifier, next_state


def context_config(config):
    """The ``ContextPredictionConfig`` with every field of a ``NextStateConfig``."""
    return cp.ContextPredictionConfig(**{f.name: getattr(config, f.name) for f in dataclasses.fields(config)})


def reference_in_domains(reference: str, env: Any, sources: Sources, episodes: int):
    """Table II's ``table2.Reference`` for the reference collector ``reference``: its transitions
    drawn in given domains (spots' Uniform; findbox's reach into the box; a trained policy;
    random). Episodic references run in chunks of the size a collector of ``episodes``
    episodes uses, so each reuses one compiled rollout for every split, collector and seed."""
    if reference == "uniform":
        return spots_table2.uniform_reference(env)
    if reference in POLICY_METHODS:
        run = sources.policies[reference]
        size = default_batch_size(env, episodes, None, batching.resolve(run.config.env_batching, env))
        return table2.episode_reference(table2.policy_in_domains(env, run.config, run.ts, size))
    size = default_batch_size(env, episodes, None, batching.resolve("auto", env))
    if reference == "box_reach":
        return table2.episode_reference(table2.box_reach_in_domains(env, size))
    if reference == "random":
        return table2.episode_reference(table2.random_in_domains(env, sources.random_action_std, size))
    raise ValueError(f"no Table II reference in given domains for collector {reference!r}")


# table2's record keys -> results.json's per-collector metrics
TABLE2_KEYS = {"error_after": "next_state_error_after", "error_vs_n": "next_state_error_vs_t",
               "curve_lengths": "next_state_curve_lengths", "error_by_dim": "next_state_error_by_dim",
               "error_by_region": "next_state_error_by_region", "best_step": "next_state_best_step",
               "updates_run": "next_state_updates_run", "floor_after": "next_state_floor_after",
               "floor_vs_n": "next_state_floor_vs_t", "floor_by_region": "next_state_floor_by_region"}


def table2_record(protocol: Protocol, env: Any, reference, train, held, config, seed: int) -> dict[str, Any]:
    """Table II's metrics of one collector (``domcur_jax.evaluation.table2``; spots adds the
    regions and the Bayes floor, ``spots_table2``)."""

    settings = table2.Table2Settings(after=protocol.pred_after)
    breakdown = spots_table2.breakdown(env, settings) if protocol.env_name == "spots" else None
    r = table2.evaluate_collector(train, held, reference, context_config(config), seed, settings, protocol.dims,
                                  breakdown)
    return {**{TABLE2_KEYS[k]: v for k, v in r.items() if k in TABLE2_KEYS},
            "next_state_validation": {"steps": r["validation_steps"], "losses": r["validation_losses"]}}


def evaluate_seed(seed: int, protocol: Protocol, env: Any, collect: Mapping[str, Collect],
                  labels: Mapping[str, str], bar: Any, reference, figures: Path | None = None) -> SeedResult:
    """Seed ``seed`` of the evaluation; ``reference`` is Table II's ``table2.Reference``
    (``reference_in_domains``), ``bar`` a tqdm bar advanced once per task, ``figures`` (if
    given) receives each collector's trajectory figure."""
    s = protocol.settings
    seconds = dict.fromkeys(PHASES, 0.0)
    per: dict[str, dict[str, Any]] = {name: {} for name in protocol.collectors}

    @contextlib.contextmanager
    def task(what: str, phase: str):
        bar.set_postfix_str(f"seed {seed}: {what}")
        t0 = time.time()
        yield
        seconds[phase] += time.time() - t0
        bar.update(1)

    data, info = {}, {}
    for i, name in enumerate(protocol.collectors):
        with task(f"collect {name}", "collect_s"):
            data[name], info[name] = collect[name](env, s.episodes, collector_key(seed, i))
    if figures is not None:
        for name in protocol.collectors:
            trajectory_figure(protocol.env_name, env, labels[name], data[name], info[name],
                              figures / f"trajectories_{name}.png")
    if protocol.bayes_ns:
        with task("Bayes posterior", "bayes_s"):
            for name in protocol.collectors:
                ll = bayes_log_likelihoods(env, data[name], protocol.bayes_ns)
                per[name]["bayes_loglik"] = [float(v) for v in ll.mean(axis=0)]
                per[name]["bayes_loglik_episode_std"] = [float(v) for v in ll.std(axis=0)]
    splits = {name: split_episodes(seed, i, data[name], s.sequence_steps) for i, name in enumerate(protocol.collectors)}
    id_config, ns_config = model_configs(s, seed)
    for name in protocol.collectors:
        train, held = splits[name]
        rec = per[name]
        with task(f"identifier on {name}", "identifier_s"):
            ident = sm.train_identifier(train, id_config)
            curve = np.asarray(sm.identification_error(ident, held))
            rec["xi_error_vs_t"] = [float(v) for v in curve]
            rec["xi_error_after"] = sm.error_after(curve, protocol.xi_after)
            rec["mean_guess_error"] = sm.mean_prediction_error(train, held)
            rec["final_identifier_loss"] = float(np.mean(np.asarray(ident.losses)[-20:]))
            rec["identifier_best_step"] = ident.validation.best_step
            rec["identifier_updates_run"] = ident.validation.updates_run
            rec["identifier_validation"] = validation_curve(ident.validation)
        with task(f"next-state model on {name}", "next_state_s"):
            rec.update(table2_record(protocol, env, reference, train, held, ns_config, seed))
    return SeedResult(per_collector=per, seconds=seconds)
