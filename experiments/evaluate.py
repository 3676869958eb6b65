"""Reproduce the paper's evaluation (Tables I and II, the Bayes figure) for one env.

    python -m experiments.evaluate --env {spots,fetchslide,findbox,scene} [--scene FILE.toml]
                                   [--runs DIR ...] [--seeds K]
                                   [--out DIR] [--preset auto|cpu|gpu] [--episodes N]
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
   - the LSTM next-state model is trained on its train split and tested on the *reference*
     collector's held-out split (spots: Uniform; fetchslide: the task policy; findbox: reach into
     the box): Table II = mean squared error of Delta s after 50 observed samples, in the units of
     the reference data's Delta s statistics (``delta_statistics`` of the seed's reference data,
     one scale for every collector). FetchSlide scores the puck's position and velocity only (the
     paper: friction moves nothing else); spots and findbox every state dimension.
   - both sequence models keep the parameters of the update with the lowest loss on 10 % of
     their train split, held back from training (``sequence_models``, "Model selection");
     ``results.json`` records that update per collector and seed (``*_best_step``);
   - spots only: the exact Bayes posterior (``bayes_spots``) gives mean log p(xi_true | first n
     transitions), n in {10, 20, 50, 100, 200, 500}, on 500-step episodes.
3. **Outputs** in OUT: ``table1_xi_error.{md,csv}``, ``table2_next_state.{md,csv}`` (mean ± std
   over seeds, std with ddof=1, 0 for one seed, and every seed's value in the CSV),
   ``bayes_loglik.{png,csv}`` (spots), ``xi_error_vs_t.png``, ``next_state_error_vs_t.png``,
   ``trajectories_<collector>.png`` (first seed), ``results.json`` (settings, every number, all
   curves per seed, timings) and ``runs/`` when policies were trained here.

Collectors (``--collectors`` picks a subset; the reference is required)
  spots:      domain_curiosity, curiosity, random_1, random_5, random_10, random_20, uniform
  fetchslide: domain_curiosity, curiosity, random, task
  findbox:    domain_curiosity, curiosity, random, random_reach, box_reach
(random = Gaussian actions; spots sigma in {1, 5, 10, 20}, the others the preset's
``random_action_std``.)

Defaults and why
----------------
The cpu preset must fit ``--env spots`` in <= 30 min on 2 CPU cores *including* training the two
policies. Measured on the 2-core dev CPU (JAX 0.10.2), the default command took 25 min 54 s on
2026-12-16 with the code that set these defaults (policies 760 s: domain curiosity's 900 iterations, then
curiosity's 600 after the shared model-only warm-up; collection 27 s, Bayes 8 s, identifiers
417 s, next-state models 337 s for 7 collectors x 2 seeds). Before curiosity continued from
domain curiosity's warm-up (and with 700 iterations) it took 31 min 29 s; on 2026-12-14, with
an older spots preset, 24 min 54 s. The identifier makes 2000 updates because with 1500 the
held-out best was at the last or next-to-last check for domain curiosity and Uniform (still
improving). Per collector
and seed: 4800 episodes (3840 train / 960 held-out) of 500 steps (the Bayes figure needs
n = 500); collecting is cheap (seconds), and with ~1000 episodes the identifier overfitted (training loss falling while the held-out error rose to the mean-guess
level), whereas the cost of an update does not grow with the data. The sequence models see only
the **first 100 transitions** of every episode (the tables need 50; an LSTM update costs ~T):
identifier 2000 updates (lr 3e-3), next-state model 1000 updates (lr 1e-3; 3e-3 made models
trained on narrow data extrapolate worse), 64 episodes each (~30 s + ~24 s per collector and
seed), 2 seeds. The gpu preset: 8000 episodes, the first 100 transitions,
3000 / 2000 updates of 256 episodes, 3 seeds (the LSTMs are sequential in T, so a GPU mostly
buys the larger batch). fetchslide and findbox on the cpu preset are smoke-scale (64 / 16
episodes, 300 / 200 updates): their numbers mean nothing; use a GPU. ``--episodes``,
``--evaluator-steps`` (both models' updates) and ``--episode-length`` (shorter episodes; Table I
then reports after min(50 or 200, T) samples and Table II after min(50, T - 1), and says so)
override the preset, e.g. for tests.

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
import csv
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from experiments.cli import ArgumentParser, UsageError, run_main

TRAIN_FRACTION = 0.8
PREDICTION_AFTER = 50  # observed samples before the Table II next-state error
XI_ERROR_AFTER = {"spots": 50, "fetchslide": 50, "findbox": 200, "scene": 50}
POLICY_LABELS = {"domain_curiosity": "Domain curiosity", "curiosity": "Curiosity", "task": "Task policy"}
# (name, label) in the paper's row order.
COLLECTORS: dict[str, tuple[tuple[str, str], ...]] = {
    "spots": (
        ("random_1", "Random (sigma 1)"), ("random_5", "Random (sigma 5)"),
        ("random_10", "Random (sigma 10)"), ("random_20", "Random (sigma 20)"),
        ("curiosity", "Curiosity"), ("uniform", "Uniform"), ("domain_curiosity", "Domain curiosity"),
    ),
    "fetchslide": (
        ("random", "Random"), ("task", "Task policy"), ("curiosity", "Curiosity"),
        ("domain_curiosity", "Domain curiosity"),
    ),
    "findbox": (
        ("random", "Random"), ("random_reach", "Random reach"), ("curiosity", "Curiosity"),
        ("domain_curiosity", "Domain curiosity"), ("box_reach", "Reach into box (reference, knows xi)"),
    ),
    # A user's scene (--scene FILE.toml) has no task or hand-made policy: random is the reference.
    "scene": (("random", "Random"), ("curiosity", "Curiosity"), ("domain_curiosity", "Domain curiosity")),
}
REFERENCE = {"spots": "uniform", "fetchslide": "task", "findbox": "box_reach", "scene": "random"}
PAPER_ENV_NAMES = {"spots": "SpotsAndHoneypots", "fetchslide": "FetchSlide", "findbox": "PandaFindBox",
                   "scene": "Scene"}


@dataclasses.dataclass(frozen=True)
class EvalSettings:
    """Sizes of one evaluation (see the module docstring for the defaults)."""

    episodes: int  # per collector and seed
    seeds: int
    episode_length: int  # steps per collected episode
    sequence_steps: int  # the first transitions of each episode the sequence models see
    identifier_steps: int  # updates of each xi identifier
    next_state_steps: int  # updates of each next-state model
    batch_size: int  # episodes per update
    identifier_lr: float = 3e-3
    next_state_lr: float = 1e-3
    identifier_noise: float = 0.0  # IdentifierConfig.input_noise (normalised units)


def default_settings(env_name: str, preset: str) -> EvalSettings:
    gpu = preset == "gpu"
    if env_name == "spots":
        if gpu:
            return EvalSettings(8000, 3, 500, 100, 3000, 2000, 256)
        return EvalSettings(4800, 2, 500, 100, 2000, 1000, 64)
    if env_name == "fetchslide":
        # The paper regularises the friction identifier with small Gaussian noise on the state
        # (variance 4e-4); here 0.02 std on the normalised inputs.
        if gpu:
            return EvalSettings(8000, 3, 50, 50, 3000, 2000, 256, identifier_noise=0.02)
        return EvalSettings(64, 2, 50, 50, 300, 300, 32, identifier_noise=0.02)
    if gpu:
        return EvalSettings(4000, 3, 250, 250, 3000, 2000, 256)
    return EvalSettings(16, 2, 250, 250, 200, 200, 16)


def scene_settings(scene: str, preset: str, episode_length: int) -> EvalSettings:
    """Sizes for a scene env: a generic base (episodes of the scene's length, the sequence
    models on the first 100 transitions) with the scene file's [evaluate.<preset>] applied."""
    from experiments.configs import scene as scene_presets

    if preset == "gpu":
        base = EvalSettings(4000, 3, episode_length, min(100, episode_length), 3000, 2000, 256)
    else:
        base = EvalSettings(512, 2, episode_length, min(100, episode_length), 1000, 500, 64)
    overrides = scene_presets.evaluation_overrides(scene, preset)
    try:
        return dataclasses.replace(base, **overrides)
    except TypeError as error:
        raise UsageError(f"{scene}: [evaluate.{preset}]: {error}") from None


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
                   help=f"one of {', '.join(PRESET_NAMES)}: sizes of the evaluation and of any policy trained here; "
                        "auto = cpu on a CPU, gpu otherwise")
    p.add_argument("--episodes", type=int, help="episodes per collector and seed (default: the preset's)")
    p.add_argument("--collectors", nargs="+", metavar="NAME",
                   help="collectors to evaluate (default: all of the env's; the reference one is required)")
    p.add_argument("--evaluator-steps", type=int, help="training updates of each identifier / next-state model")
    p.add_argument("--episode-length", type=int, help="steps per collected episode (default: the preset's)")
    p.add_argument("--train-iterations", type=int, help="iterations of policies trained here (default: the preset's)")
    p.add_argument("--train-num-envs", type=int, help="parallel episodes of policies trained here (default: the preset's)")
    return p


@dataclasses.dataclass
class PolicyRun:
    method: str
    path: Path
    config: Any = None  # TrainConfig
    ts: Any = None  # TrainState, once loaded
    trained_here: bool = False
    run_plan: Any = None  # experiments.run.Plan for policies to train
    warm_start: str | None = None  # whose model-only warm-up a policy trained here continued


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
    scene: str | None = None  # the scene file of --env scene


# --- run directories ---------------------------------------------------------------------


def _json_normal(x: Any) -> Any:
    return json.loads(json.dumps(x))


def train_config_from_record(record: dict):
    """Rebuild the TrainConfig that experiments.run saved (``config.json["train"]``)."""
    from domcur_jax.ppo import PPOConfig
    from domcur_jax.train import ModelConfig, TrainConfig

    tuples = lambda d: {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}  # noqa: E731
    record = dict(record)
    ppo = PPOConfig(**tuples(record.pop("ppo")))
    model = ModelConfig(**tuples(record.pop("model")))
    return TrainConfig(ppo=ppo, model=model, **tuples(record))


def _saved_buffer_episodes(ckpt_dir: Path, step: int) -> int | None:
    """Episodes in the checkpoint's model buffer (its capacity depends on the device it ran on)."""
    import logging

    absl_logger = logging.getLogger("absl")
    level = absl_logger.level
    absl_logger.setLevel(logging.ERROR)  # orbax warns about a metadata file it does not need here
    try:
        import orbax.checkpoint as ocp

        meta = ocp.StandardCheckpointer().metadata((ckpt_dir / str(step) / "default").absolute())
        tree = getattr(meta, "item_metadata", meta)
        tree = getattr(tree, "tree", tree)
        return 2 * int(tree["buffer"]["obs"].shape[0])
    except Exception:  # metadata layout differs: fall back to this device's capacity
        return None
    finally:
        absl_logger.setLevel(level)


def _env_overrides(record: dict) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in record.items()}


def read_run(path: Path, env_name: str, env_overrides: dict, allowed_methods: tuple[str, ...]) -> PolicyRun:
    """Check a run directory (config.json, env, method, env set-up, a checkpoint); load nothing."""
    from domcur_jax import checkpoint

    config_path = path / "config.json"
    if not config_path.is_file():
        raise UsageError(f"--runs {path}: not a run directory (no config.json)")
    try:
        saved = json.loads(config_path.read_text())
        run_env, method = saved["env"], saved["method"]
    except (ValueError, KeyError, TypeError) as error:
        raise UsageError(f"--runs {path}: unreadable config.json ({type(error).__name__}: {error})") from None
    if run_env != env_name:
        raise UsageError(f"--runs {path} is a {run_env!r} run, but --env is {env_name!r}")
    if method not in allowed_methods:
        raise UsageError(f"--runs {path} trained method {method!r}; for {env_name} the evaluated policies are: "
                         f"{', '.join(allowed_methods)}")
    overrides = saved.get("env_overrides", {})
    if _json_normal(overrides) != _json_normal(env_overrides):
        raise UsageError(f"--runs {path} was trained with env overrides {_json_normal(overrides)}, this evaluation "
                         f"uses {_json_normal(env_overrides)} (the preset's)")
    try:
        config = train_config_from_record(saved["train"])
    except (KeyError, TypeError, ValueError) as error:
        raise UsageError(f"--runs {path}: config.json's train section does not fit this version ({error})") from None
    if checkpoint.trained_state_dir(path) is None:
        raise UsageError(f"--runs {path}: no checkpoint in {path / 'checkpoints'} (nor a policy export in {path / 'policy'})")
    return PolicyRun(method=method, path=path, config=config)


def load_policy(run: PolicyRun, env_name: str, env_overrides: dict) -> PolicyRun:
    """Restore the run's latest TrainState (raises domcur_jax.checkpoint.CheckpointError)."""
    import jax

    import envs
    from domcur_jax import checkpoint
    from domcur_jax.train import buffer_capacity, make_train

    env = envs.make(env_name, **env_overrides)
    ckpt_dir = checkpoint.trained_state_dir(run.path)  # full checkpoints, or else the lean policy export
    step = checkpoint.latest_step(ckpt_dir)
    capacity = _saved_buffer_episodes(ckpt_dir, step) or buffer_capacity(env, run.config)[0]
    init_fn, _ = make_train(env, run.config, buffer_episodes=capacity)
    run.ts = checkpoint.restore(ckpt_dir, init_fn(jax.random.PRNGKey(0)))
    return run


# --- planning ----------------------------------------------------------------------------


def _positive(name: str, value: int | None) -> None:
    if value is not None and (not isinstance(value, int) or value <= 0):
        raise UsageError(f"{name} must be a positive integer, got {value}")


def plan_from_args(args: argparse.Namespace) -> Plan:
    """Validate everything, check and restore --runs; raises UsageError and writes nothing."""
    import envs
    from domcur_jax.checkpoint import CheckpointError
    from experiments import run as run_cli
    from experiments.configs import scene as scene_presets

    if not args.env:
        raise UsageError(f"--env is required; allowed: {', '.join(sorted(COLLECTORS))}")
    env_name = args.env
    if env_name not in COLLECTORS:
        allowed = sorted(COLLECTORS)
        known = env_name in envs.names()
        raise UsageError(f"{'no evaluation defined for' if known else 'unknown'} environment {env_name!r}; "
                         f"allowed: {', '.join(allowed)}")
    try:
        preset = scene_presets.preset_for(env_name, args.preset, args.scene)
    except ValueError as error:
        raise UsageError(str(error)) from None
    for name in ("seeds", "episodes", "evaluator_steps", "episode_length", "train_iterations", "train_num_envs"):
        _positive("--" + name.replace("_", "-"), getattr(args, name))
    if env_name == scene_presets.SCENE_ENV:
        scene_length = envs.make(env_name, **preset.env_overrides).episode_length
        base = scene_settings(args.scene, preset.name, scene_length)
    else:
        base = default_settings(env_name, preset.name)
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
    settings = dataclasses.replace(settings, sequence_steps=min(settings.sequence_steps, settings.episode_length),
                                   batch_size=min(settings.batch_size, max(1, round(TRAIN_FRACTION * settings.episodes))))
    names = [name for name, _ in COLLECTORS[env_name]]
    notes: list[str] = []
    if args.collectors:
        unknown = [c for c in args.collectors if c not in names]
        if unknown:
            raise UsageError(f"unknown collector(s) {', '.join(unknown)} for {env_name}; allowed: {', '.join(names)}")
        if REFERENCE[env_name] not in args.collectors:
            raise UsageError(f"--collectors must include {REFERENCE[env_name]!r}: Table II tests every next-state "
                             f"model on its data")
        collectors = [n for n in names if n in args.collectors]
    else:
        collectors = names
    after = XI_ERROR_AFTER[env_name]
    if settings.sequence_steps < after:
        notes.append(f"episodes of {settings.sequence_steps} steps: Table I reports the xi error after "
                     f"{settings.sequence_steps} samples instead of {after}")
    if settings.sequence_steps <= PREDICTION_AFTER:
        notes.append(f"episodes of {settings.sequence_steps} steps: Table II reports the next-state error after "
                     f"{settings.sequence_steps - 1} observed samples instead of {PREDICTION_AFTER}")
    env_overrides = dict(preset.env_overrides)
    try:
        envs.make(env_name, **env_overrides, episode_length=settings.episode_length)
    except ValueError as error:
        raise UsageError(str(error)) from None

    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else Path("evaluations") / f"{env_name}-{preset.name}-{stamp}"
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        hint = f"; reuse its policies with --runs {out / 'runs'}/*" if (out / "runs").is_dir() else ""
        raise UsageError(f"--out {out} exists and is not empty; choose a new directory{hint}")

    needed = [m for m in POLICY_LABELS if m in collectors]
    policies: dict[str, PolicyRun] = {}
    for raw in args.runs or []:
        policy = read_run(Path(raw), env_name, env_overrides, tuple(m for m in POLICY_LABELS if m in names))
        if policy.method in policies:
            raise UsageError(f"--runs: two runs of method {policy.method!r} ({policies[policy.method].path}, {raw})")
        if policy.method in needed:
            policies[policy.method] = policy
        else:
            notes.append(f"--runs {raw} ({policy.method}) is not among the chosen collectors; ignored")
    for method in needed:
        if method in policies:
            continue
        argv = ["--env", env_name, "--method", method, "--preset", preset.name, "--seed", "0",
                "--out", str(out / "runs" / f"{env_name}-{method}")] + (["--scene", args.scene] if args.scene else [])
        if args.train_iterations:
            argv += ["--iterations", str(args.train_iterations)]
        if args.train_num_envs:
            argv += ["--num-envs", str(args.train_num_envs)]
        try:
            run_plan = run_cli.plan_from_args(run_cli.build_parser().parse_args(argv))
        except run_cli.UsageError as error:
            raise UsageError(f"training {method}: {error}") from None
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
    return Plan(env_name=env_name, preset_name=preset.name, settings=settings, out=out, collectors=collectors,
                policies=policies, env_overrides=env_overrides, notes=notes, scene=args.scene)


# --- collection ----------------------------------------------------------------------------


def collect(name: str, env: Any, plan: Plan, num_episodes: int, key) -> tuple[Any, dict]:
    """(data, per-step info (N, T)) of collector ``name``."""
    from domcur_jax.evaluation import collectors as C

    if name in POLICY_LABELS:
        policy = plan.policies[name]
        return C.collect_policy(env, policy.config, policy.ts, num_episodes, key, return_info=True)
    if name.startswith("random_") and name != "random_reach":
        return C.collect_random(env, float(name.split("_", 1)[1]), num_episodes, key, return_info=True)
    if name == "random":
        from experiments.configs import scene as scene_presets

        sigma = scene_presets.preset_for(plan.env_name, plan.preset_name, plan.scene).train.random_action_std
        return C.collect_random(env, sigma, num_episodes, key, return_info=True)
    if name == "uniform":
        return C.collect_uniform(env, num_episodes, key), {}
    if name == "random_reach":
        return C.collect_random_reach(env, num_episodes, key, return_info=True)
    if name == "box_reach":
        return C.collect_box_reach(env, num_episodes, key, return_info=True)
    raise ValueError(f"unknown collector {name!r}")


def bayes_log_likelihoods(env: Any, data, ns: list[int], chunk: int = 512):
    """(N, len(ns)) log p(xi_true | first n transitions) (``bayes_spots``), in chunks of episodes
    (bounded memory); IndependentTransitions: n transitions are their 2n observations."""
    import numpy as np

    from domcur_jax.evaluation import bayes_spots
    from domcur_jax.evaluation.collectors import IndependentTransitions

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


def collector_label(env_name: str, name: str) -> str:
    return dict(COLLECTORS[env_name])[name]


# --- tables ------------------------------------------------------------------------------


def _spread(values) -> tuple[float, float]:
    import numpy as np

    v = np.asarray(values, np.float64)
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def _fmt(mean: float, std: float) -> str:
    return f"{mean:.3g} ± {std:.2g}"


def write_table(path_stem: Path, title: str, column: str, rows: list[tuple[str, str, list[float]]],
                metric: str, n: int, note: str = "") -> str:
    """Markdown (returned and written to .md) and CSV of rows (name, label, per-seed values)."""
    seeds = len(rows[0][2]) if rows else 0
    lines = [f"### {title}", "", f"| Method | {column} |", "|---|---|"]
    for _, label, values in rows:
        lines.append(f"| {label} | {_fmt(*_spread(values))} |")
    lines += ["", f"mean ± std over {seeds} seed(s) (std with ddof=1){'; ' + note if note else ''}", ""]
    markdown = "\n".join(lines)
    path_stem.with_suffix(".md").write_text(markdown)
    with open(path_stem.with_suffix(".csv"), "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["collector", "label", "metric", "n", "mean", "std", "seeds", "values"])
        for name, label, values in rows:
            mean, std = _spread(values)
            writer.writerow([name, label, metric, n, f"{mean:.6g}", f"{std:.6g}", len(values),
                             ";".join(f"{v:.6g}" for v in values)])
    return markdown


# --- execution -----------------------------------------------------------------------------


def _shares_warmup(first: PolicyRun, second: PolicyRun) -> bool:
    """Whether ``second`` can continue from ``first``'s model-only warm-up: both trained
    here, same seed and length, configs equal but for the method (the warm-up does not
    depend on it; domcur_jax.train)."""
    a, b = first.run_plan, second.run_plan
    return (first.trained_here and second.trained_here and a.seed == b.seed and a.iterations == b.iterations
            and dataclasses.replace(a.train_config, method=b.method) == b.train_config
            and a.env_overrides == b.env_overrides)


def _train_policies(plan: Plan) -> None:
    """Train the policies not given with --runs. Curiosity continues from domain
    curiosity's model-only warm-up when both are trained here (the same state it would
    reach itself, at the warm-up's cost once: 5-6 min of the spots cpu evaluation)."""
    import jax
    import numpy as np

    from experiments import run as run_cli

    warmups: dict[str, run_cli.WarmStart] = {}
    for policy in plan.policies.values():
        if not policy.trained_here:
            continue
        print(f"[domcur-jax] evaluate: training the {policy.method} policy into {policy.path}")
        run_plan = policy.run_plan
        donor = next((d for d in warmups if _shares_warmup(plan.policies[d], policy)), None)
        warm_start = warmups.get(donor)
        if warm_start is not None:
            policy.warm_start = warm_start.source
            print(f"[domcur-jax] evaluate: {policy.method} continues from the {donor} run's model-only warm-up")
        end_of_warmup = min(run_plan.train_config.model_warmup, run_plan.iterations)
        kept: list = []

        def keep_warmup(ts, end=end_of_warmup, kept=kept):
            if int(ts.iteration) == end:
                # A host copy: the next train_step donates ts, and a second device copy of
                # the model buffer could overflow the device memory it was sized to fill.
                kept.append(jax.tree.map(lambda x: np.array(x, copy=True), ts))

        run_cli.execute(run_plan, warm_start=warm_start, on_state=None if warm_start else keep_warmup)
        if kept:
            warmups[policy.method] = run_cli.WarmStart(
                kept[0], f"the model-only warm-up of {policy.path} ({policy.method}, iterations 1-{end_of_warmup})")
        load_policy(policy, plan.env_name, plan.env_overrides)


def _trajectory_figure(env_name: str, env: Any, name: str, label: str, data, info, path: Path) -> None:
    from domcur_jax.evaluation.collectors import IndependentTransitions, rollout_view
    from experiments import plots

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


def execute(plan: Plan) -> dict:
    import jax
    import numpy as np
    from tqdm import tqdm

    import envs
    from domcur_jax import compilation_cache
    from domcur_jax.evaluation import bayes_spots
    from domcur_jax.evaluation import sequence_models as sm
    from domcur_jax.evaluation.collectors import truncate
    from domcur_jax.evaluation.dataset import split
    from experiments import plots

    compilation_cache.enable()
    s = plan.settings
    print(f"[domcur-jax] evaluate env={plan.env_name} preset={plan.preset_name} seeds={s.seeds} "
          f"episodes={s.episodes}x{s.episode_length} steps (sequence models: first {s.sequence_steps}) "
          f"updates: identifier {s.identifier_steps}, next-state {s.next_state_steps}; backend={jax.default_backend()}")
    for note in plan.notes:
        print(f"[domcur-jax] note: {note}")
    t_start = time.time()
    plan.out.mkdir(parents=True, exist_ok=True)
    _train_policies(plan)
    t_policies = time.time() - t_start

    env = envs.make(plan.env_name, **plan.env_overrides, episode_length=s.episode_length)
    reference = REFERENCE[plan.env_name]
    xi_after = min(XI_ERROR_AFTER[plan.env_name], s.sequence_steps)
    pred_after = min(PREDICTION_AFTER, s.sequence_steps - 1)
    dims = None
    if plan.env_name == "fetchslide":
        from envs import fetch_slide

        dims = list(range(12))[fetch_slide.PUCK_POS] + list(range(12))[fetch_slide.PUCK_VEL]
    bayes_ns = [n for n in bayes_spots.DEFAULT_NS if n <= s.episode_length] if plan.env_name == "spots" else []
    per: dict[str, dict[str, list]] = {
        n: {"xi_error_after": [], "mean_guess_error": [], "xi_error_vs_t": [], "next_state_error_after": [],
            "next_state_error_vs_t": [], "bayes_loglik": [], "bayes_loglik_episode_std": [],
            "final_identifier_loss": [], "final_next_state_loss": [],
            "identifier_best_step": [], "next_state_best_step": []}
        for n in plan.collectors
    }
    timings = {"policies_s": round(t_policies, 1), "collect_s": 0.0, "bayes_s": 0.0, "identifier_s": 0.0,
               "next_state_s": 0.0}
    tasks_per_seed = 3 * len(plan.collectors) + (1 if bayes_ns else 0)
    with tqdm(total=s.seeds * tasks_per_seed, desc="evaluate", dynamic_ncols=True) as bar:
        for seed in range(s.seeds):
            key = jax.random.fold_in(jax.random.PRNGKey(seed), 7)
            data, info = {}, {}
            for i, name in enumerate(plan.collectors):
                bar.set_postfix_str(f"seed {seed}: collect {name}")
                t0 = time.time()
                data[name], info[name] = collect(name, env, plan, s.episodes, jax.random.fold_in(key, i))
                timings["collect_s"] += time.time() - t0
                bar.update(1)
            if seed == 0:
                for name in plan.collectors:
                    _trajectory_figure(plan.env_name, env, name, collector_label(plan.env_name, name), data[name],
                                       info[name], plan.out / f"trajectories_{name}.png")
            if bayes_ns:
                bar.set_postfix_str(f"seed {seed}: Bayes posterior")
                t0 = time.time()
                for name in plan.collectors:
                    ll = bayes_log_likelihoods(env, data[name], bayes_ns)
                    per[name]["bayes_loglik"].append([float(v) for v in ll.mean(axis=0)])
                    per[name]["bayes_loglik_episode_std"].append([float(v) for v in ll.std(axis=0)])
                timings["bayes_s"] += time.time() - t0
                bar.update(1)
            splits = {}
            for i, name in enumerate(plan.collectors):
                d = truncate(data[name], s.sequence_steps)
                splits[name] = split(d, TRAIN_FRACTION, jax.random.fold_in(jax.random.PRNGKey(seed), 1000 + i))
            ref_train, ref_test = splits[reference]
            common = sm.delta_statistics(truncate(data[reference], s.sequence_steps))
            id_config = sm.IdentifierConfig(steps=s.identifier_steps, batch_size=s.batch_size, seed=seed,
                                            learning_rate=s.identifier_lr, input_noise=s.identifier_noise)
            ns_config = sm.NextStateConfig(steps=s.next_state_steps, batch_size=s.batch_size, seed=seed,
                                           learning_rate=s.next_state_lr)
            for name in plan.collectors:
                train, held = splits[name]
                bar.set_postfix_str(f"seed {seed}: identifier on {name}")
                t0 = time.time()
                ident = sm.train_identifier(train, id_config)
                curve = np.asarray(sm.identification_error(ident, held))
                rec = per[name]
                rec["xi_error_vs_t"].append([float(v) for v in curve])
                rec["xi_error_after"].append(sm.error_after(curve, xi_after))
                rec["mean_guess_error"].append(sm.mean_prediction_error(train, held))
                rec["final_identifier_loss"].append(float(np.mean(np.asarray(ident.losses)[-20:])))
                rec["identifier_best_step"].append(ident.validation.best_step)
                timings["identifier_s"] += time.time() - t0
                bar.update(1)
                bar.set_postfix_str(f"seed {seed}: next-state model on {name}")
                t0 = time.time()
                model = sm.train_next_state(train, ns_config)
                curve = np.asarray(sm.next_state_error(model, ref_test, common, dims))
                rec["next_state_error_vs_t"].append([float(v) for v in curve])
                rec["next_state_error_after"].append(sm.prediction_error_after(curve, pred_after))
                rec["final_next_state_loss"].append(float(np.mean(np.asarray(model.losses)[-20:])))
                rec["next_state_best_step"].append(model.validation.best_step)
                timings["next_state_s"] += time.time() - t0
                bar.update(1)

    # --- tables, figures, results.json -------------------------------------------------------
    env_title = PAPER_ENV_NAMES[plan.env_name]
    labels = {n: collector_label(plan.env_name, n) for n in plan.collectors}
    rows1 = [(n, labels[n], per[n]["xi_error_after"]) for n in plan.collectors]
    guess = [float(np.mean([per[n]["mean_guess_error"][k] for n in plan.collectors])) for k in range(s.seeds)]
    rows1.append(("mean_guess", "(guess the mean xi: no data)", guess))
    table1 = write_table(
        plan.out / "table1_xi_error", f"Table I: xi prediction error after {xi_after} samples",
        f"{env_title}", rows1, "xi_error_after", xi_after,
        note=f"held-out episodes ({1 - TRAIN_FRACTION:.0%}); identifier trained on the first {s.sequence_steps} "
             f"transitions of {round(TRAIN_FRACTION * s.episodes)} episodes, {s.identifier_steps} updates")
    rows2 = [(n, labels[n] + (" (reference)" if n == reference and "reference" not in labels[n] else ""),
              per[n]["next_state_error_after"]) for n in plan.collectors]
    dims_note = "puck position and velocity" if dims else "all state dimensions"
    table2 = write_table(
        plan.out / "table2_next_state",
        f"Table II: next-state prediction error after observing {pred_after} samples",
        f"{env_title}", rows2, "next_state_error_after", pred_after,
        note=f"tested on the {labels[reference]} held-out data; squared error of Delta s in units of the reference "
             f"data's Delta s std, mean over {dims_note}")
    markdown = [table1, table2]
    curves_xi = {labels[n]: (np.arange(1, s.sequence_steps + 1), *_curve_stats(per[n]["xi_error_vs_t"]))
                 for n in plan.collectors}
    plots.error_curves(curves_xi, plan.out / "xi_error_vs_t.png", "transitions seen", "mean ||xi_hat - xi||",
                       title=f"{env_title}: xi identification (held-out, mean ± std over seeds)",
                       baseline=float(np.mean(guess)), baseline_label="guess the mean xi", mark=xi_after)
    curves_ns = {labels[n]: (np.arange(s.sequence_steps), *_curve_stats(per[n]["next_state_error_vs_t"]))
                 for n in plan.collectors}
    plots.error_curves(curves_ns, plan.out / "next_state_error_vs_t.png", "transitions observed",
                       "next-state error (reference units)", logy=True, mark=pred_after,
                       title=f"{env_title}: next-state error on the {labels[reference]} data")
    if bayes_ns:
        curves_b = {labels[n]: (bayes_ns, *_curve_stats(per[n]["bayes_loglik"])) for n in plan.collectors}
        plots.error_curves(curves_b, plan.out / "bayes_loglik.png", "transitions n", "mean log p(xi_true | first n)",
                           title=f"{env_title}: exact Bayes posterior (mean ± std over seeds)", logx=True)
        with open(plan.out / "bayes_loglik.csv", "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["collector", "label", "n", "mean", "std", "seeds", "values"])
            for n in plan.collectors:
                values = np.asarray(per[n]["bayes_loglik"])
                for j, count in enumerate(bayes_ns):
                    mean, std = _spread(values[:, j])
                    writer.writerow([n, labels[n], count, f"{mean:.6g}", f"{std:.6g}", s.seeds,
                                     ";".join(f"{v:.6g}" for v in values[:, j])])
        bayes_md = ["### Exact Bayes posterior: mean log p(xi_true | first n transitions)", "",
                    "| Method | " + " | ".join(f"n={n}" for n in bayes_ns) + " |",
                    "|---|" + "---|" * len(bayes_ns)]
        for n in plan.collectors:
            values = np.asarray(per[n]["bayes_loglik"])
            bayes_md.append(f"| {labels[n]} | " + " | ".join(_fmt(*_spread(values[:, j])) for j in range(len(bayes_ns)))
                            + " |")
        markdown.append("\n".join(bayes_md + [""]))
    timings = {k: round(v, 1) for k, v in timings.items()}
    timings["total_s"] = round(time.time() - t_start, 1)
    results = {
        "env": plan.env_name, "preset": plan.preset_name, "settings": dataclasses.asdict(s),
        "train_fraction": TRAIN_FRACTION, "xi_error_after_samples": xi_after,
        "next_state_error_after_samples": pred_after, "reference": reference,
        "next_state_dims": dims, "bayes_ns": bayes_ns, "collectors": plan.collectors, "labels": labels,
        "policies": {m: {"run": str(p.path), "trained_here": p.trained_here, "warm_start": p.warm_start,
                         "iteration": int(jax.device_get(p.ts.iteration))} for m, p in plan.policies.items()},
        "notes": plan.notes,
        "table1": {n: dict(zip(("mean", "std"), _spread(v)), values=v) for n, _, v in rows1},
        "table2": {n: dict(zip(("mean", "std"), _spread(v)), values=v) for n, _, v in rows2},
        "per_collector": per, "timings": timings, "scene": plan.scene,
        "backend": jax.default_backend(), "jax_version": jax.__version__,
    }
    (plan.out / "results.json").write_text(json.dumps(results, indent=1))
    print("\n" + "\n".join(markdown))
    print(f"[domcur-jax] evaluate: {timings['total_s']:.0f} s; wrote {plan.out}")
    return results


def _curve_stats(curves) -> tuple[Any, Any]:
    import numpy as np

    c = np.asarray(curves, np.float64)
    return c.mean(axis=0), (c.std(axis=0, ddof=1) if c.shape[0] > 1 else np.zeros(c.shape[1]))


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), plan_from_args, execute, argv)


if __name__ == "__main__":
    sys.exit(main())
