"""Reproduce the paper's evaluation (Tables I and II, the Bayes figure) for one env.

    python -m experiments.evaluate --env {spots,fetchslide,findbox,scene} [--scene FILE.toml]
                                   [--runs DIR ...] [--seeds K] [--first-seed N]
                                   [--out DIR] [--preset auto|cpu|gpu|paper] [--episodes N]
                                   [--collectors NAME ...] [--evaluator-steps K]
                                   [--episode-length T] [--prediction-after N]
                                   [--train-iterations N] [--train-num-envs N]

1. **Policies.** The learned collectors (domain curiosity, curiosity; FetchSlide also the
   ``task`` policy, PPO on the task reward) come from ``experiments.run`` directories given
   with ``--runs`` (config.json says env and method; the TrainConfig is rebuilt from it and the
   latest checkpoint restored), or, for every method not given, are trained here with the
   preset under ``OUT/runs/<env>-<method>`` (training seed 0), once for all seeds
   (``policies``).
2. **Per seed** (``--seeds``; default 2 on the cpu preset, 3 on gpu; seeds 0 .. K-1, or from
   ``--first-seed``, so that one evaluation's seeds can run as separate commands; ``seed``): every
   collector records ``--episodes`` fresh episodes (``experiments.collectors``); the data are
   split 80/20 into train / held-out episodes; then, for each collector, from scratch:
   - the xi identifier (3 FC -> LSTM(8) -> 3 FC) is trained on its train split and scored on
     its held-out split: Table I = mean ||xi_hat - xi|| after 50 samples (spots, fetchslide) or
     200 (findbox), and the error-vs-t curve;
   - Table II, every env (the paper's definition; ``domcur_jax.evaluation.table2``): an LSTM
     model adapts on the first n transitions of the collector's episode and predicts
     transitions of the reference collector drawn in that episode's domain (spots: Uniform;
     fetchslide: the task policy; findbox: reach into the box; a scene: random; the episodic
     references run one episode in each episode's xi and give K of its transitions); it is
     trained so on the train split (32 targets per episode) and scored on the held-out
     episodes (64 each, at most T): Table II = squared error of s' in the env's units after n = 50
     (``--prediction-after``), summed over x, y and alpha (spots), the puck's position and
     velocity (fetchslide: friction moves nothing else) or every dimension, with its curve over
     n and per state dimension. spots adds the error per region
     (``next_state_error_by_region.png``) and Table II's floor: the same quantity for the
     Bayes-optimal predictor (``bayes_next_state``) on the same context and targets, the least
     error any model could reach, so a collector's value and the model's shortfall can be told
     apart;
   - both sequence models keep the parameters of the check with the lowest loss on 20 % of
     their train split's episodes, held back from training, and stop once ``patience`` checks
     in a row improved it by less than ``min_rel_improvement`` (``early_stopping``; the
     preset's update count is then a budget). The tables' "updates kept" column and
     results.json (``updates_kept``, ``updates_run``, ``per_collector.*_validation``) give the
     counts and curves per seed, and ``validation_curves.png`` draws them;
   - spots only: the exact Bayes posterior (``bayes_spots``) gives mean log p(xi_true | first n
     transitions), n in {10, 20, 50, 100, 200, 500}, on 500-step episodes; n Uniform
     transitions are their 2n observations.
3. **Outputs** in OUT (``evaluation``): ``table1_xi_error.{md,csv}``,
   ``table2_next_state.{md,csv}`` (mean ± std over seeds, std with ddof=1, 0 for one seed, and
   every seed's value in the CSV), ``table2_bayes_floor.{md,csv}`` (spots), ``bayes_loglik.{png,csv}`` (spots), ``xi_error_vs_t.png``,
   ``next_state_error_vs_t.png``, ``validation_curves.png``, ``next_state_error_by_region.png``
   (spots), ``trajectories_<collector>.png`` (first seed),
   ``results.json`` (settings, every number, all curves per seed, timings) and ``runs/`` when
   policies were trained here.

The sizes of each preset are ``settings``'; ``--episodes``, ``--evaluator-steps`` (both
models' updates) and ``--episode-length`` override them (shorter episodes: Table I reports
after min(50 or 200, T) samples and Table II after min(n, T), and says so). Bad input
(unknown env / preset / collector, a bad number, a --runs directory that is not a run, is of
another env or method, or whose checkpoint does not restore, an --out that is not empty) gets
one ``error:`` line and exit code 2 before anything is written.
"""
from __future__ import annotations

import argparse

from experiments.cli import DETERMINISTIC_HELP, ArgumentParser, non_negative_int, positive_int, run_main
from experiments.configs.presets import PRESET_NAMES
from experiments.evaluate.evaluation import execute
from experiments.evaluate.plan import plan_from_args


def build_parser() -> argparse.ArgumentParser:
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
    p.add_argument("--seeds", type=positive_int, help="evaluation seeds: new data and new evaluators each (default: 2 cpu, 3 gpu)")
    p.add_argument("--first-seed", type=non_negative_int, default=0, metavar="N",
                   help="run evaluation seeds N .. N + seeds - 1 (default 0), so that one evaluation's seeds can run "
                        "as separate commands; benchmarks.spots_tables merges their results.json files")
    p.add_argument("--out", help="new (or empty) output directory (default evaluations/<env>-<preset>-<time>)")
    p.add_argument("--preset", default="auto",
                   help=f"one of {', '.join(PRESET_NAMES)}: sizes of the evaluation and settings of any policy trained "
                        "here; auto = cpu on a CPU, gpu otherwise; paper = the paper's settings, sized like auto")
    p.add_argument("--episodes", type=positive_int, help="episodes per collector and seed (default: the preset's)")
    p.add_argument("--collectors", nargs="+", metavar="NAME",
                   help="collectors to evaluate (default: all of the env's; the reference one is required)")
    p.add_argument("--evaluator-steps", type=positive_int, help="training updates of each identifier / next-state model")
    p.add_argument("--episode-length", type=positive_int, help="steps per collected episode (default: the preset's)")
    p.add_argument("--prediction-after", type=positive_int, metavar="N",
                   help="Table II: collector transitions observed before the next-state error (default 50, the paper's)")
    p.add_argument("--train-iterations", type=positive_int, help="iterations of policies trained here (default: the preset's)")
    p.add_argument("--train-num-envs", type=positive_int, help="parallel episodes of policies trained here (default: the preset's)")
    p.add_argument("--deterministic", action="store_true",
                   help=f"{DETERMINISTIC_HELP}; the config.json of a policy trained here records it")
    return p


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), plan_from_args, execute, argv)

