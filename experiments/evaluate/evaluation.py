"""One evaluation end to end: the policies trained here, every seed, then Tables I/II (and
the Bayes table), the figures and results.json."""
from __future__ import annotations

import dataclasses
import json
import time
from typing import Any

import jax
import numpy as np
from tqdm import tqdm

import envs
from domcur_jax import compilation_cache
from experiments import collectors as registry
from experiments import plots
from experiments.evaluate import tables
from experiments.evaluate.plan import EvalPlan
from experiments.evaluate.policies import train_policies
from experiments.evaluate.seed import METRICS, PHASES, evaluate_seed, reference_in_domains, tasks_per_seed
from experiments.evaluate.settings import PAPER_ENV_NAMES, TRAIN_FRACTION, Protocol, make_protocol


def execute(plan: EvalPlan) -> dict:
    """Train the missing policies, evaluate every seed, then write the tables, figures and results.json."""
    compilation_cache.enable()
    s = plan.settings
    print(f"[domcur-jax] evaluate env={plan.env_name} preset={plan.preset_name} seeds={s.seeds} "
          f"episodes={s.episodes}x{s.episode_length} steps (sequence models: first {s.sequence_steps}) "
          f"updates: identifier {s.identifier_steps}, next-state {s.next_state_steps}; backend={jax.default_backend()}")
    for note in plan.notes:
        print(f"[domcur-jax] note: {note}")
    t_start = time.time()
    plan.out.mkdir(parents=True, exist_ok=True)
    train_policies(plan.policies.values(), plan.env_name, plan.env_overrides)
    timings = {"policies_s": round(time.time() - t_start, 1), **dict.fromkeys(PHASES, 0.0)}

    env = envs.make(plan.env_name, **plan.env_overrides, episode_length=s.episode_length)
    protocol = make_protocol(plan.env_name, plan.collectors, registry.REFERENCE[plan.env_name], s)
    labels = {n: registry.label(plan.env_name, n) for n in plan.collectors}
    sources = registry.Sources(policies={m: p.run for m, p in plan.policies.items()},
                               random_action_std=plan.random_action_std)
    collect = {n: registry.REGISTRY[plan.env_name][n].build(sources) for n in plan.collectors}
    reference = reference_in_domains(protocol.reference, env, sources, s.episodes)
    per: dict[str, dict[str, list]] = {n: {m: [] for m in METRICS} for n in plan.collectors}
    with tqdm(total=s.seeds * tasks_per_seed(protocol), desc="evaluate", dynamic_ncols=True) as bar:
        for seed in s.seed_numbers():
            result = evaluate_seed(seed, protocol, env, collect, labels, bar, reference,
                                   figures=plan.out if seed == s.first_seed else None)
            for name, record in result.per_collector.items():
                for metric, value in record.items():
                    per[name][metric].append(value)
            for phase, seconds in result.seconds.items():
                timings[phase] += seconds
    return write_outputs(plan, protocol, labels, per, timings, t_start)


def _curve_stats(curves) -> tuple[Any, Any]:
    c = np.asarray(curves, np.float64)
    return c.mean(axis=0), (c.std(axis=0, ddof=1) if c.shape[0] > 1 else np.zeros(c.shape[1]))


def _write_table1(plan: EvalPlan, protocol: Protocol, labels: dict[str, str],
                  per: dict[str, dict[str, list]]) -> tuple[list[tables.Row], list[float], str]:
    """Table I (with the guess-the-mean row); returns (its rows, the per-seed guess errors, its markdown)."""
    s, names, xi_after = plan.settings, plan.collectors, protocol.xi_after
    rows1 = [(n, labels[n], per[n]["xi_error_after"]) for n in names]
    guess = [float(np.mean([per[n]["mean_guess_error"][k] for n in names])) for k in range(s.seeds)]
    rows1.append(("mean_guess", "(guess the mean xi: no data)", guess))
    table1 = tables.write_table(
        plan.out / "table1_xi_error", f"Table I: xi prediction error after {xi_after} samples",
        f"{PAPER_ENV_NAMES[plan.env_name]}", rows1, "xi_error_after", xi_after,
        note=f"held-out episodes ({1 - TRAIN_FRACTION:.0%}); identifier trained on the first {s.sequence_steps} "
             f"transitions of {round(TRAIN_FRACTION * s.episodes)} episodes, at most {s.identifier_steps} updates "
             f"(early stopping{'' if s.identifier_patience else ': off'}), keeping the best on a validation split",
        kept={n: per[n]["identifier_best_step"] for n in names}, kept_of=s.identifier_steps)
    return rows1, guess, table1


def _write_table2(plan: EvalPlan, protocol: Protocol, labels: dict[str, str],
                  per: dict[str, dict[str, list]]) -> tuple[list[tables.Row], str]:
    """Table II (the reference collector marked); returns (its rows, its markdown)."""
    names, reference, pred_after = plan.collectors, protocol.reference, protocol.pred_after
    rows2 = [(n, labels[n] + (" (reference)" if n == reference and "reference" not in labels[n] else ""),
              per[n]["next_state_error_after"]) for n in names]
    table2_note = (f"the model adapts on the first {pred_after} transitions of each held-out episode of the "
                   f"collector and predicts transitions of {labels[reference]} drawn in that episode's domain; "
                   f"squared error of s' in the env's units, summed over {protocol.dims_label}")
    table2 = tables.write_table(
        plan.out / "table2_next_state",
        f"Table II: next-state prediction error after observing {pred_after} samples",
        f"{PAPER_ENV_NAMES[plan.env_name]}", rows2, "next_state_error_after", pred_after,
        note=table2_note,
        kept={n: per[n]["next_state_best_step"] for n in names}, kept_of=plan.settings.next_state_steps)
    return rows2, table2


def _write_floor_table(plan: EvalPlan, protocol: Protocol, floor_rows: list[tables.Row]) -> str:
    """Table II's floor (spots): the Bayes-optimal predictor's error on the same targets; its markdown."""
    return tables.write_table(
        plan.out / "table2_bayes_floor",
        f"Table II's floor: the Bayes-optimal predictor's error after observing {protocol.pred_after} samples",
        f"{PAPER_ENV_NAMES[plan.env_name]}", floor_rows, "next_state_floor_after", protocol.pred_after,
        note="the same targets and context as Table II; the least error any model reading them could reach")


def _plot_figures(plan: EvalPlan, protocol: Protocol, labels: dict[str, str], per: dict[str, dict[str, list]],
                  guess: list[float]) -> None:
    """The error-vs-t curves of both models, their validation curves and (spots) Table II's error by region."""
    s, names, reference = plan.settings, plan.collectors, protocol.reference
    env_title = PAPER_ENV_NAMES[plan.env_name]
    curves_xi = {labels[n]: (np.arange(1, s.sequence_steps + 1), *_curve_stats(per[n]["xi_error_vs_t"])) for n in names}
    plots.error_curves(curves_xi, plan.out / "xi_error_vs_t.png", "transitions seen", "mean ||xi_hat - xi||",
                       title=f"{env_title}: xi identification (held-out, mean ± std over seeds)",
                       baseline=float(np.mean(guess)), baseline_label="guess the mean xi", mark=protocol.xi_after)
    curves_ns = {labels[n]: (per[n]["next_state_curve_lengths"][0], *_curve_stats(per[n]["next_state_error_vs_t"]))
                 for n in names}
    plots.error_curves(curves_ns, plan.out / "next_state_error_vs_t.png", "collector transitions observed",
                       "next-state error (env units)", logy=True, mark=protocol.pred_after,
                       title=f"{env_title}: next-state error on {labels[reference]} transitions")
    plots.validation_curves(
        {"xi identifier": {labels[n]: [(v["steps"], v["losses"]) for v in per[n]["identifier_validation"]] for n in names},
         "next-state model": {labels[n]: [(v["steps"], v["losses"]) for v in per[n]["next_state_validation"]]
                              for n in names}},
        plan.out / "validation_curves.png", title=f"{env_title}: validation loss per collector (one line per seed)")
    if plan.env_name == "spots":
        plots.region_errors({labels[n]: {r: float(np.mean([seed[r]["contribution"] for seed in
                                                              per[n]["next_state_error_by_region"]]))
                                         for r in per[n]["next_state_error_by_region"][0]} for n in names},
                            plan.out / "next_state_error_by_region.png",
                            title=f"{env_title}: Table II error by region of the Uniform test transition "
                                  f"(mean over seeds)")


def _write_bayes(plan: EvalPlan, labels: dict[str, str], per: dict[str, dict[str, list]],
                 bayes_ns: list[int]) -> str:
    """The exact Bayes posterior's log-likelihood of the true xi: its figure and table; the table's markdown."""
    names, env_title = plan.collectors, PAPER_ENV_NAMES[plan.env_name]
    curves_b = {labels[n]: (bayes_ns, *_curve_stats(per[n]["bayes_loglik"])) for n in names}
    plots.error_curves(curves_b, plan.out / "bayes_loglik.png", "transitions n", "mean log p(xi_true | first n)",
                       title=f"{env_title}: exact Bayes posterior (mean ± std over seeds)", logx=True)
    return tables.write_curve_table(
        plan.out / "bayes_loglik.csv", "Exact Bayes posterior: mean log p(xi_true | first n transitions)",
        [(n, labels[n], per[n]["bayes_loglik"]) for n in names], bayes_ns)


def _results(plan: EvalPlan, protocol: Protocol, labels: dict[str, str], per: dict[str, dict[str, list]],
             rows: tuple[list[tables.Row], list[tables.Row], list[tables.Row]], bayes_ns: list[int],
             timings: dict[str, float]) -> dict:
    """results.json's content: the settings, the policies used, the tables from their ``rows``
    (Table I, II, II's floor) and every seed's records."""
    s, names, (rows1, rows2, floor_rows) = plan.settings, plan.collectors, rows
    return {
        "env": plan.env_name, "preset": plan.preset_name, "settings": dataclasses.asdict(s),
        "train_fraction": TRAIN_FRACTION, "xi_error_after_samples": protocol.xi_after,
        "next_state_error_after_samples": protocol.pred_after, "reference": protocol.reference,
        "next_state_dims": list(protocol.dims) if protocol.dims else None, "bayes_ns": bayes_ns,
        "collectors": names, "labels": labels,
        "policies": {m: {"run": str(p.run.path), "trained_here": p.trained_here, "warm_start": p.warm_start,
                         "iteration": int(jax.device_get(p.run.ts.iteration))} for m, p in plan.policies.items()},
        "notes": plan.notes,
        "table1": {n: dict(zip(("mean", "std"), tables.spread(v)), values=v,
                           **({"updates_kept": per[n]["identifier_best_step"],
                               "updates_run": per[n]["identifier_updates_run"]} if n in per else {}))
                   for n, _, v in rows1},
        "table2": {n: dict(zip(("mean", "std"), tables.spread(v)), values=v,
                           updates_kept=per[n]["next_state_best_step"],
                           updates_run=per[n]["next_state_updates_run"]) for n, _, v in rows2},
        "table2_floor": {n: dict(zip(("mean", "std"), tables.spread(v)), values=v) for n, _, v in floor_rows},
        "per_collector": per, "timings": timings, "scene": plan.scene,
        "backend": jax.default_backend(), "jax_version": jax.__version__,
    }


def write_outputs(plan: EvalPlan, protocol: Protocol, labels: dict[str, str], per: dict[str, dict[str, list]],
                  timings: dict[str, float], t_start: float) -> dict:
    """Tables I/II (and the Bayes table), the figures and results.json; returns the results."""
    rows1, guess, table1 = _write_table1(plan, protocol, labels, per)
    rows2, table2 = _write_table2(plan, protocol, labels, per)
    markdown = [table1, table2]
    floor_rows = ([(n, labels[n], per[n]["next_state_floor_after"]) for n in plan.collectors]
                  if plan.env_name == "spots" else [])
    if floor_rows:
        markdown.append(_write_floor_table(plan, protocol, floor_rows))
    _plot_figures(plan, protocol, labels, per, guess)
    bayes_ns = list(protocol.bayes_ns)
    if bayes_ns:
        markdown.append(_write_bayes(plan, labels, per, bayes_ns))
    timings = {k: round(v, 1) for k, v in timings.items()}
    timings["total_s"] = round(time.time() - t_start, 1)
    results = _results(plan, protocol, labels, per, (rows1, rows2, floor_rows), bayes_ns, timings)
    (plan.out / "results.json").write_text(json.dumps(results, indent=1))
    print("\n" + "\n".join(markdown))
    print(f"[domcur-jax] evaluate: {timings['total_s']:.0f} s; wrote {plan.out}")
    return results
