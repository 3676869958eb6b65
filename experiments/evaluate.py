"""Reproduce the paper's evaluation (Tables I and II, the Bayes figure) for one env.

    python -m experiments.evaluate --env {spots,fetchslide,findbox,scene} [--scene FILE.toml]
                                   [--runs DIR ...] [--seeds K]
                                   [--out DIR] [--preset auto|cpu|gpu|paper] [--episodes N]
                                   [--collectors NAME ...] [--evaluator-steps K]
                                   [--episode-length T] [--train-iterations N] [--train-num-envs N]

What it does
------------
1. **Policies.** The learned collectors (domain curiosity, curiosity; FetchSlide also the
   ``task`` policy, PPO on the task reward) come from ``experiments.run`` directories: given with
   ``--runs`` (config.json says env and method; the TrainConfig is rebuilt from it and the latest
   checkpoint restored), or, for every method not given, trained here with the preset under
   ``OUT/runs/<env>-<method>`` (training seed 0). Policies are trained **once**; the seeds below
   repeat everything after training.
2. **Per seed** (``--seeds``; default 2 on the cpu preset, 3 on gpu): every collector records
   ``--episodes`` fresh episodes (``domcur_jax.evaluation.collectors``); the data are split 80/20
   into train / held-out episodes; then, for each collector, from scratch:
   - the xi identifier (3 FC -> LSTM(8) -> 3 FC) is trained on its train split and scored on its
     held-out split: Table I = mean ||xi_hat - xi|| after 50 samples (spots, fetchslide) or 200
     (findbox), and the error-vs-t curve;
   - Table II, spots (the paper's definition; ``domcur_jax.evaluation.spots_table2``): an LSTM
     model adapts on the first n transitions of the collector's episode and predicts Uniform
     transitions drawn in that episode's domain; it is trained so on the train split (32 Uniform
     targets per episode) and scored on the held-out episodes (64 each): Table II = squared
     error of s' in the env's units, summed over x, y and alpha, after n = 50, with its curve
     over n, per state dimension and per region (``next_state_error_by_region.png``).
   - Table II, other envs: the LSTM next-state model is trained on its train split and tested
     on the *reference* collector's held-out split (fetchslide: the task policy; findbox: reach
     into the box), whose own transitions are its context: mean squared error of Delta s after
     50 observed samples, in the units of the reference data's Delta s statistics
     (``delta_statistics``, one scale for every collector). FetchSlide scores the puck's
     position and velocity only (the paper: friction moves nothing else); findbox every state
     dimension.
   - both sequence models keep the parameters of the check with the lowest loss on 20 % of
     their train split's episodes, held back from training, and stop once ``patience`` checks
     in a row improved it by less than ``min_rel_improvement`` (``early_stopping``; the
     preset's update count is then a budget). The tables' "updates kept" column and
     ``results.json`` (``updates_kept``, ``updates_run``, ``per_collector.*_best_step``,
     ``*_updates_run``, ``*_validation``) give the counts and curves per seed, and
     ``validation_curves.png`` draws them;
   - spots only: the exact Bayes posterior (``bayes_spots``) gives mean log p(xi_true | first n
     transitions), n in {10, 20, 50, 100, 200, 500}, on 500-step episodes.
3. **Outputs** in OUT: ``table1_xi_error.{md,csv}``, ``table2_next_state.{md,csv}`` (mean ± std
   over seeds, std with ddof=1, 0 for one seed, and every seed's value in the CSV),
   ``bayes_loglik.{png,csv}`` (spots), ``xi_error_vs_t.png``, ``next_state_error_vs_t.png``,
   ``validation_curves.png``, ``next_state_error_by_region.png`` (spots),
   ``trajectories_<collector>.png`` (first seed), ``results.json`` (settings, every number, all
   curves per seed, timings) and ``runs/`` when policies were trained here.

Collectors (``--collectors`` picks a subset; the reference is required)
  spots:      domain_curiosity, curiosity, random_1, random_5, random_10, random_20, uniform
  fetchslide: domain_curiosity, curiosity, random, task
  findbox:    domain_curiosity, curiosity, random, random_reach, box_reach
  scene:      domain_curiosity, curiosity, random (a user's scene, --scene FILE.toml: random is the reference)
(random = Gaussian actions; spots sigma in {1, 5, 10, 20}, the others the preset's
``random_action_std``.)

Defaults and why
----------------
The cpu preset must fit ``--env spots`` in <= 30 min on 2 CPU cores *including* training the two
policies (what it costs: benchmarks/RESULTS.md). Per collector and seed: 16000 episodes (12800
train / 3200 held-out) of 500 steps (the Bayes figure needs n = 500); collecting is cheap and the
cost of an update does not grow with the data, whereas with 4800 episodes the identifiers of
Uniform and domain curiosity plateaued at 3.2 / 0.89 (16000: 3.1 / 0.66). The sequence models
see only the **first 60 transitions** of every episode (the tables need 50; an LSTM update
costs ~T). Both train on 64 episodes per update until the validation loss (checked every 200
updates) has improved by less than 0.5 % over 3 checks, twice continuing from the best check
with 0.3x the learning rate, then keep the best check (budgets: identifier 8000 updates at lr
3e-3, next-state model 6000 at lr 1e-3; 3e-3 made models trained on narrow data extrapolate
worse), 2 seeds. The gpu preset: 8000 episodes, the first 100 transitions, 3000 / 2000 updates of
256 episodes, 3 seeds (the LSTMs are sequential in T, so a GPU mostly buys the larger batch).
fetchslide and findbox on the cpu preset are smoke-scale (64 / 16 episodes, 300 / 200 updates):
their numbers mean nothing; use a GPU. ``--episodes``, ``--evaluator-steps`` (both models'
updates) and ``--episode-length`` (shorter episodes; Table I then reports after min(50 or 200,
T) samples and Table II after min(50, T - 1), and says so) override the preset, e.g. for tests.

Modules: ``eval_settings`` (sizes, what is measured), ``collector_registry`` (name -> label
and builder), ``runs_io`` (run directories, policies), ``policy_training`` (policies trained
here), ``eval_seed`` (one seed), ``tables`` (Markdown / CSV).

Uniform data are independent transitions (``dataset.IndependentTransitions``), which the
chained ``TransitionDataset`` cannot hold; ``sequence_models`` trains and scores on either layout
through the same per-transition features concat(s, a, s' - s) (the tests check that both
layouts of the same transitions give the same models and errors). The Bayes posterior of n
Uniform transitions uses their 2n observations (s and s' each carry an alpha).

Bad input (unknown env / preset / collector, a bad number, a --runs directory that is not a run,
is of another env or method, or whose checkpoint does not restore, an --out that is not empty)
gets one ``error:`` line and exit code 2 before anything is written.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from experiments import collector_registry as registry
from experiments import tables
from experiments.cli import ArgumentParser, UsageError, run_main
from experiments.eval_settings import (
    CONTEXT_TABLE2_ENVS, PAPER_ENV_NAMES, PREDICTION_AFTER, TRAIN_FRACTION, XI_ERROR_AFTER, EvalSettings, Protocol,
    default_settings, make_protocol, scene_settings,
)
from experiments import runs_io
from experiments.runs_io import PolicyRun, load_policy, read_run

# Re-exported: callers (tests, older scripts) import it from here; it lives in runs_io.
train_config_from_record = runs_io.train_config_from_record

REFERENCE = registry.REFERENCE
# (name, label) per env in table order; experiments.run's --help lists them.
COLLECTORS: dict[str, tuple[tuple[str, str], ...]] = {env: registry.rows(env) for env in registry.REGISTRY}


def build_parser() -> argparse.ArgumentParser:
    from experiments.configs.presets import PRESET_NAMES

    p = ArgumentParser(
        prog="python -m experiments.evaluate",
        description="Collect data with every collector, train the xi identifier and the next-state model on it, "
                    "and write the paper's Tables I/II and figures.",
    )
    p.add_argument("--env", help="environment: spots, fetchslide, findbox or scene (required)")
    p.add_argument("--scene", metavar="TOML", help="the scene file of --env scene (docs/scene.md)")
    p.add_argument("--runs", nargs="+", metavar="DIR",
                   help="experiments.run directories with trained policies (domain_curiosity, curiosity; fetchslide "
                        "also task); methods not given are trained here under OUT/runs")
    p.add_argument("--seeds", type=int, help="evaluation seeds: new data and new evaluators each (default: 2 cpu, 3 gpu)")
    p.add_argument("--out", help="new (or empty) output directory (default evaluations/<env>-<preset>-<time>)")
    p.add_argument("--preset", default="auto",
                   help=f"one of {', '.join(PRESET_NAMES)}: sizes of the evaluation and settings of any policy trained "
                        "here; auto = cpu on a CPU, gpu otherwise; paper = the paper's settings, sized like auto")
    p.add_argument("--episodes", type=int, help="episodes per collector and seed (default: the preset's)")
    p.add_argument("--collectors", nargs="+", metavar="NAME",
                   help="collectors to evaluate (default: all of the env's; the reference one is required)")
    p.add_argument("--evaluator-steps", type=int, help="training updates of each identifier / next-state model")
    p.add_argument("--episode-length", type=int, help="steps per collected episode (default: the preset's)")
    p.add_argument("--train-iterations", type=int, help="iterations of policies trained here (default: the preset's)")
    p.add_argument("--train-num-envs", type=int, help="parallel episodes of policies trained here (default: the preset's)")
    return p


@dataclasses.dataclass
class Plan:
    env_name: str
    preset_name: str
    settings: EvalSettings
    out: Path
    collectors: list[str]
    policies: dict[str, PolicyRun]
    env_overrides: dict
    notes: list[str]
    random_action_std: float  # of the ``random`` collectors without a sigma of their own
    scene: str | None = None  # the scene file of --env scene


# --- planning ----------------------------------------------------------------------------


def _positive(name: str, value: int | None) -> None:
    if value is not None and (not isinstance(value, int) or value <= 0):
        raise UsageError(f"{name} must be a positive integer, got {value}")


def _settings(args: argparse.Namespace, env_name: str, preset: Any) -> EvalSettings:
    from experiments.configs import scene as scene_presets

    if env_name == scene_presets.SCENE_ENV:
        import envs

        scene_length = envs.make(env_name, **preset.env_overrides).episode_length
        base = scene_settings(args.scene, preset.size, scene_length)
    else:
        base = default_settings(env_name, preset.size)
    settings = dataclasses.replace(
        base,
        episodes=args.episodes or base.episodes,
        seeds=args.seeds or base.seeds,
        episode_length=args.episode_length or base.episode_length,
        identifier_steps=args.evaluator_steps or base.identifier_steps,
        next_state_steps=args.evaluator_steps or base.next_state_steps,
    )
    if settings.episodes < 4:
        raise UsageError(f"--episodes must be >= 4 (an 80/20 split per collector), got {settings.episodes}")
    return dataclasses.replace(settings, sequence_steps=min(settings.sequence_steps, settings.episode_length),
                               batch_size=min(settings.batch_size, max(1, round(TRAIN_FRACTION * settings.episodes))))


def _collectors(chosen: list[str] | None, env_name: str) -> list[str]:
    names = registry.names(env_name)
    if not chosen:
        return names
    unknown = [c for c in chosen if c not in names]
    if unknown:
        raise UsageError(f"unknown collector(s) {', '.join(unknown)} for {env_name}; allowed: {', '.join(names)}")
    if REFERENCE[env_name] not in chosen:
        raise UsageError(f"--collectors must include {REFERENCE[env_name]!r}: Table II tests every next-state "
                         f"model on its data")
    return [n for n in names if n in chosen]


def _short_episode_notes(env_name: str, sequence_steps: int) -> list[str]:
    notes = []
    after = XI_ERROR_AFTER[env_name]
    if sequence_steps < after:
        notes.append(f"episodes of {sequence_steps} steps: Table I reports the xi error after "
                     f"{sequence_steps} samples instead of {after}")
    if sequence_steps <= PREDICTION_AFTER:
        notes.append(f"episodes of {sequence_steps} steps: Table II reports the next-state error after "
                     f"{sequence_steps - 1} observed samples instead of {PREDICTION_AFTER}")
    return notes


def _new_out(given: str | None, env_name: str, preset_name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(given) if given else Path("evaluations") / f"{env_name}-{preset_name}-{stamp}"
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        hint = f"; reuse its policies with --runs {out / 'runs'}/*" if (out / "runs").is_dir() else ""
        raise UsageError(f"--out {out} exists and is not empty; choose a new directory{hint}")
    return out


def _policies(args: argparse.Namespace, env_name: str, preset: Any, collectors: list[str], out: Path,
              env_overrides: dict, notes: list[str]) -> dict[str, PolicyRun]:
    """The learned collectors: from --runs (checked and restored), the others planned for training here."""
    from domcur_jax.checkpoint import CheckpointError
    from experiments.policy_training import training_plan

    needed = [m for m in registry.policy_methods(env_name) if m in collectors]
    policies: dict[str, PolicyRun] = {}
    for raw in args.runs or []:
        policy = read_run(Path(raw), env_name, env_overrides, registry.policy_methods(env_name))
        if policy.method in policies:
            raise UsageError(f"--runs: two runs of method {policy.method!r} ({policies[policy.method].path}, {raw})")
        if policy.method in needed:
            policies[policy.method] = policy
        else:
            notes.append(f"--runs {raw} ({policy.method}) is not among the chosen collectors; ignored")
    for method in needed:
        if method in policies:
            continue
        run_plan = training_plan(env_name, method, preset, out / "runs" / f"{env_name}-{method}",
                                 iterations=args.train_iterations, num_envs=args.train_num_envs)
        policies[method] = PolicyRun(method=method, path=run_plan.out, config=run_plan.train_config,
                                     trained_here=True, run_plan=run_plan)
        notes.append(f"{method}: no --runs given, trains it here ({run_plan.iterations} iterations, "
                     f"preset {preset.name}) into {run_plan.out}")
    for policy in policies.values():
        if not policy.trained_here:
            try:
                load_policy(policy, env_name, env_overrides)
            except CheckpointError as error:
                raise UsageError(f"--runs {policy.path}: {error}") from None
    return policies


def plan_from_args(args: argparse.Namespace) -> Plan:
    """Validate everything, check and restore --runs; raises UsageError and writes nothing."""
    import envs
    from experiments.configs import scene as scene_presets

    if not args.env:
        raise UsageError(f"--env is required; allowed: {', '.join(sorted(registry.REGISTRY))}")
    env_name = args.env
    if env_name not in registry.REGISTRY:
        known = env_name in envs.names()
        raise UsageError(f"{'no evaluation defined for' if known else 'unknown'} environment {env_name!r}; "
                         f"allowed: {', '.join(sorted(registry.REGISTRY))}")
    try:
        preset = scene_presets.preset_for(env_name, args.preset, args.scene)
    except ValueError as error:
        raise UsageError(str(error)) from None
    for name in ("seeds", "episodes", "evaluator_steps", "episode_length", "train_iterations", "train_num_envs"):
        _positive("--" + name.replace("_", "-"), getattr(args, name))
    settings = _settings(args, env_name, preset)
    collectors = _collectors(args.collectors, env_name)
    notes = _short_episode_notes(env_name, settings.sequence_steps)
    env_overrides = dict(preset.env_overrides)
    try:
        envs.make(env_name, **env_overrides, episode_length=settings.episode_length)
    except ValueError as error:
        raise UsageError(str(error)) from None
    out = _new_out(args.out, env_name, preset.name)
    policies = _policies(args, env_name, preset, collectors, out, env_overrides, notes)
    return Plan(env_name=env_name, preset_name=preset.name, settings=settings, out=out, collectors=collectors,
                policies=policies, env_overrides=env_overrides, notes=notes,
                random_action_std=preset.train.random_action_std, scene=args.scene)


# --- execution -----------------------------------------------------------------------------


def execute(plan: Plan) -> dict:
    import jax
    from tqdm import tqdm

    import envs
    from domcur_jax import compilation_cache
    from experiments.eval_seed import METRICS, PHASES, evaluate_seed, tasks_per_seed
    from experiments.policy_training import train_policies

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
    protocol = make_protocol(plan.env_name, plan.collectors, REFERENCE[plan.env_name], s)
    labels = {n: registry.label(plan.env_name, n) for n in plan.collectors}
    sources = registry.Sources(policies=plan.policies, random_action_std=plan.random_action_std)
    collect = {n: registry.REGISTRY[plan.env_name][n].build(sources) for n in plan.collectors}
    per: dict[str, dict[str, list]] = {n: {m: [] for m in METRICS} for n in plan.collectors}
    with tqdm(total=s.seeds * tasks_per_seed(protocol), desc="evaluate", dynamic_ncols=True) as bar:
        for seed in range(s.seeds):
            result = evaluate_seed(seed, protocol, env, collect, labels, bar, figures=plan.out if seed == 0 else None)
            for name, record in result.per_collector.items():
                for metric, value in record.items():
                    per[name][metric].append(value)
            for phase, seconds in result.seconds.items():
                timings[phase] += seconds
    return write_outputs(plan, protocol, labels, per, timings, t_start)


# --- outputs -------------------------------------------------------------------------------


def _curve_stats(curves) -> tuple[Any, Any]:
    import numpy as np

    c = np.asarray(curves, np.float64)
    return c.mean(axis=0), (c.std(axis=0, ddof=1) if c.shape[0] > 1 else np.zeros(c.shape[1]))


def write_outputs(plan: Plan, protocol: Protocol, labels: dict[str, str], per: dict[str, dict[str, list]],
                  timings: dict[str, float], t_start: float) -> dict:
    """Tables I/II (and the Bayes table), the figures and results.json; returns the results."""
    import jax
    import numpy as np

    from experiments import plots

    s, names, reference = plan.settings, plan.collectors, protocol.reference
    xi_after, pred_after = protocol.xi_after, protocol.pred_after
    env_title = PAPER_ENV_NAMES[plan.env_name]
    rows1 = [(n, labels[n], per[n]["xi_error_after"]) for n in names]
    guess = [float(np.mean([per[n]["mean_guess_error"][k] for n in names])) for k in range(s.seeds)]
    rows1.append(("mean_guess", "(guess the mean xi: no data)", guess))
    table1 = tables.write_table(
        plan.out / "table1_xi_error", f"Table I: xi prediction error after {xi_after} samples",
        f"{env_title}", rows1, "xi_error_after", xi_after,
        note=f"held-out episodes ({1 - TRAIN_FRACTION:.0%}); identifier trained on the first {s.sequence_steps} "
             f"transitions of {round(TRAIN_FRACTION * s.episodes)} episodes, at most {s.identifier_steps} updates "
             f"(early stopping{'' if s.identifier_patience else ': off'}), keeping the best on a validation split",
        kept={n: per[n]["identifier_best_step"] for n in names}, kept_of=s.identifier_steps)
    rows2 = [(n, labels[n] + (" (reference)" if n == reference and "reference" not in labels[n] else ""),
              per[n]["next_state_error_after"]) for n in names]
    dims_note = "puck position and velocity" if protocol.dims else "all state dimensions"
    context_table2 = plan.env_name in CONTEXT_TABLE2_ENVS
    table2_note = (f"the model adapts on {pred_after} transitions of each held-out episode of the collector and "
                   f"predicts Uniform transitions in that episode's domain; squared error of s' in the env's units, "
                   f"summed over x, y and alpha" if context_table2 else
                   f"tested on the {labels[reference]} held-out data; squared error of Delta s in units of the "
                   f"reference data's Delta s std, mean over {dims_note}")
    table2 = tables.write_table(
        plan.out / "table2_next_state",
        f"Table II: next-state prediction error after observing {pred_after} samples",
        f"{env_title}", rows2, "next_state_error_after", pred_after,
        note=table2_note,
        kept={n: per[n]["next_state_best_step"] for n in names}, kept_of=s.next_state_steps)
    markdown = [table1, table2]
    curves_xi = {labels[n]: (np.arange(1, s.sequence_steps + 1), *_curve_stats(per[n]["xi_error_vs_t"])) for n in names}
    plots.error_curves(curves_xi, plan.out / "xi_error_vs_t.png", "transitions seen", "mean ||xi_hat - xi||",
                       title=f"{env_title}: xi identification (held-out, mean ± std over seeds)",
                       baseline=float(np.mean(guess)), baseline_label="guess the mean xi", mark=xi_after)
    curves_ns = {labels[n]: (per[n]["next_state_curve_lengths"][0] if context_table2 else np.arange(s.sequence_steps),
                             *_curve_stats(per[n]["next_state_error_vs_t"])) for n in names}
    plots.error_curves(curves_ns, plan.out / "next_state_error_vs_t.png", "transitions observed",
                       "next-state error (env units)" if context_table2 else "next-state error (reference units)",
                       logy=True, mark=pred_after, title=f"{env_title}: next-state error on the {labels[reference]} data")
    plots.validation_curves(
        {"xi identifier": {labels[n]: [(v["steps"], v["losses"]) for v in per[n]["identifier_validation"]] for n in names},
         "next-state model": {labels[n]: [(v["steps"], v["losses"]) for v in per[n]["next_state_validation"]]
                              for n in names}},
        plan.out / "validation_curves.png", title=f"{env_title}: validation loss per collector (one line per seed)")
    if context_table2:
        plots.region_errors({labels[n]: {r: float(np.mean([seed[r]["contribution"] for seed in
                                                              per[n]["next_state_error_by_region"]]))
                                         for r in per[n]["next_state_error_by_region"][0]} for n in names},
                            plan.out / "next_state_error_by_region.png",
                            title=f"{env_title}: Table II error by region of the Uniform test transition "
                                  f"(mean over seeds)")
    bayes_ns = list(protocol.bayes_ns)
    if bayes_ns:
        curves_b = {labels[n]: (bayes_ns, *_curve_stats(per[n]["bayes_loglik"])) for n in names}
        plots.error_curves(curves_b, plan.out / "bayes_loglik.png", "transitions n", "mean log p(xi_true | first n)",
                           title=f"{env_title}: exact Bayes posterior (mean ± std over seeds)", logx=True)
        markdown.append(tables.write_curve_table(
            plan.out / "bayes_loglik.csv", "Exact Bayes posterior: mean log p(xi_true | first n transitions)",
            [(n, labels[n], per[n]["bayes_loglik"]) for n in names], bayes_ns))
    timings = {k: round(v, 1) for k, v in timings.items()}
    timings["total_s"] = round(time.time() - t_start, 1)
    results = {
        "env": plan.env_name, "preset": plan.preset_name, "settings": dataclasses.asdict(s),
        "train_fraction": TRAIN_FRACTION, "xi_error_after_samples": xi_after,
        "next_state_error_after_samples": pred_after, "reference": reference,
        "next_state_dims": list(protocol.dims) if protocol.dims else None, "bayes_ns": bayes_ns,
        "collectors": names, "labels": labels,
        "policies": {m: {"run": str(p.path), "trained_here": p.trained_here, "warm_start": p.warm_start,
                         "iteration": int(jax.device_get(p.ts.iteration))} for m, p in plan.policies.items()},
        "notes": plan.notes,
        "table1": {n: dict(zip(("mean", "std"), tables.spread(v)), values=v,
                           **({"updates_kept": per[n]["identifier_best_step"],
                               "updates_run": per[n]["identifier_updates_run"]} if n in per else {}))
                   for n, _, v in rows1},
        "table2": {n: dict(zip(("mean", "std"), tables.spread(v)), values=v,
                           updates_kept=per[n]["next_state_best_step"],
                           updates_run=per[n]["next_state_updates_run"]) for n, _, v in rows2},
        "per_collector": per, "timings": timings, "scene": plan.scene,
        "backend": jax.default_backend(), "jax_version": jax.__version__,
    }
    (plan.out / "results.json").write_text(json.dumps(results, indent=1))
    print("\n" + "\n".join(markdown))
    print(f"[domcur-jax] evaluate: {timings['total_s']:.0f} s; wrote {plan.out}")
    return results


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), plan_from_args, execute, argv)


if __name__ == "__main__":
    sys.exit(main())
