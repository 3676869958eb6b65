"""Table I on findbox, split into what each collector's data hold about xi and what an
identifier gets out of them.

    python -m benchmarks.findbox_table1_split [--runs DC_RUN ...] [--collectors NAME ...]
        [--episodes N] [--episode-length T] [--seed S] [--preset cpu|gpu] [--resolution M]
        [--identifier-steps K] [--identifier-inputs NAME ...]
        [--out benchmarks/results/findbox_table1_split.json]

Per collector (``experiments.collectors``; a learned one needs its ``experiments.run``
directory in ``--runs``), N episodes with the evaluation's keys of seed S
(``experiments.evaluate.seed.collector_key``) in the preset's env, read over the first
``after`` transitions (Table I's 200, or T if shorter):

- contacts per episode: box-contact steps and the side faces of the box touched
  (``domcur_jax.evaluation.box_fit``; the top is counted apart);
- two geometric fits (``box_fit.fit_box``), each the grid posterior's geometric median:
  ``contact_points`` reads where the arm touched the box (the contact points, on the box's
  surface) and where it moved freely (its capsules outside the box); ``contact_flags`` reads
  only when it touched (some part of the arm at the box's surface at each contact step), not
  where. Their error ||estimate - xi|| is one an identifier reading the same data could reach
  (an achievable error, not a floor: a model could use more, e.g. the size of the push,
  and on box reach's data, whose actions aim at xi, far more);
  ``spread`` is the posterior's own expected error of the estimate;
- ``mean_guess``: the error of answering the mean xi of the episodes;
- each of these, and the episode counts, split by contact steps and by side faces touched.

experiments.evaluate's results.json holds no per-episode identifier errors (its
``per_collector.xi_error_vs_t`` is the mean over the held-out episodes), so its Table I cannot
be split after the fact. ``--identifier-steps K`` (K > 0) trains the evaluation's xi identifier
here (``experiments.evaluate.seed``: its 80/20 split of these episodes, its configs with K
updates) and splits its held-out errors after ``after`` samples by the same bins, beside the
fits on the same episodes. ``--identifier-inputs`` trains it once per input set, on the same
split: ``transitions`` (the evaluation's own, each step's (s, a, s' - s)); ``residual``
(each state also carries what the arm's nominal model did not explain, s_t -
nominal(s_{t-1}, a_{t-1}), zero at t = 0: contact shows there); ``hand`` (the tool centre
point's position, forward kinematics of the joints); ``residual_hand`` (both). The first
one named fills ``identifier``; all are in ``identifier_by_inputs``. Writes a JSON and prints
Markdown tables.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.cli import ArgumentParser, UsageError, non_negative_int, positive_int, run_main

ENV = "findbox"
FITS = ("contact_points", "contact_flags")
CONTACT_STEP_BINS = ((0, 0), (1, 5), (6, 20), (21, 50), (51, None))  # inclusive ranges of contact steps
SPACING = 0.01  # m between the spheres standing in for the arm's capsules
CHUNK = 32  # episodes whose evidence is built and fitted together
IDENTIFIER_INPUTS = ("transitions", "residual", "hand", "residual_hand")


@dataclasses.dataclass(frozen=True)
class SplitPlan:
    env: Any
    collectors: list[str]
    sources: Any  # experiments.collectors.Sources
    episodes: int
    seed: int
    after: int
    resolution: float
    identifier_steps: int
    preset: str
    out: Path
    identifier_inputs: tuple[str, ...] = ("transitions",)


@dataclasses.dataclass(frozen=True)
class EpisodeRecords:
    """Per episode (N,): what its first ``after`` transitions hold."""

    xi: np.ndarray  # (N, 2)
    contact_steps: np.ndarray  # (N,) int
    edges: np.ndarray  # (N,) side faces touched
    top: np.ndarray  # (N,) bool
    fits: dict[str, Any]  # fit name -> box_fit.BoxFit of numpy arrays (N, ...)
    dropped: dict[str, int]  # states / steps that lost some spheres to box_fit's member cap

    def errors(self) -> dict[str, np.ndarray]:
        out = {f: np.linalg.norm(np.asarray(self.fits[f].estimate, np.float64) - self.xi, axis=-1) for f in FITS}
        out["mean_guess"] = np.linalg.norm(self.xi.mean(axis=0) - self.xi, axis=-1)
        return out


def episode_records(env: Any, data, info: dict, after: int, resolution: float, chunk: int = CHUNK) -> EpisodeRecords:
    """Contacts, faces and both fits of every episode of ``data`` (info: its per-step records)."""
    import jax

    from domcur_jax.evaluation import box_fit as bf

    half, grid = env.box_half_size, bf.FitGrid.of_env(env, resolution)
    obs, xi = np.asarray(data.obs), np.asarray(data.xi, np.float64)
    contact = np.asarray(info["box_contact_force"])[:, :after] > 0
    faces, fits, dropped = [], {f: [] for f in FITS}, {"free": 0, "contact_flags": 0}
    for start in range(0, obs.shape[0], chunk):
        rows = slice(start, start + chunk)
        qpos = obs[rows, : after + 1, :7]
        points, valid = bf.box_contact_points(env, qpos[:, 1:], xi[rows], contact[rows])
        faces.append(bf.episode_faces(bf.touched_faces(points, xi[rows, None, None], half, valid)))
        spheres, radii = bf.robot_spheres(env, qpos, SPACING)
        free, lost = bf.free_groups(spheres, radii, contact[rows], grid, half)
        flags, lost_flags = bf.surface_evidence(spheres, radii, contact[rows], free, grid, half, SPACING)
        dropped["free"] += lost
        dropped["contact_flags"] += lost_flags
        evidence = {"contact_points": bf.point_evidence(points, valid, free), "contact_flags": flags}
        for name in FITS:
            fits[name].append(jax.device_get(bf.fit_box(bf.pack(evidence[name], power_of_two=True), grid, half)))
    faces = np.concatenate(faces)
    return EpisodeRecords(xi=xi, contact_steps=contact.sum(axis=1), edges=faces[:, : bf.SIDE_FACES].sum(axis=1),
                          top=faces[:, bf.SIDE_FACES], dropped=dropped,
                          fits={f: bf.BoxFit(*(np.concatenate(p) for p in zip(*fits[f]))) for f in FITS})


def step_bin_labels(steps: np.ndarray) -> np.ndarray:
    """Each episode's CONTACT_STEP_BINS label ("0", "1-5", ..., "51+")."""
    labels = np.empty(len(steps), object)
    for low, high in CONTACT_STEP_BINS:
        inside = (steps >= low) & (True if high is None else steps <= high)
        labels[inside] = _step_label(low, high)
    return labels


def _step_label(low: int, high: int | None) -> str:
    return f"{low}+" if high is None else (str(low) if low == high else f"{low}-{high}")


def edge_bin_labels(edges: np.ndarray) -> np.ndarray:
    from experiments.summaries import EDGE_BINS

    return np.array([EDGE_BINS[min(int(e), len(EDGE_BINS) - 1)] for e in edges], object)


def split_by(labels: np.ndarray, order: list[str], values: dict[str, np.ndarray]) -> dict[str, dict]:
    """label -> {"episodes", "fraction", and the mean of each of ``values`` (None where empty)}."""
    out = {}
    for label in order:
        inside = labels == label
        n = int(inside.sum())
        out[label] = {"episodes": n, "fraction": n / len(labels),
                      **{k: float(v[inside].mean()) if n else None for k, v in values.items()}}
    return out


def split_record(rec: EpisodeRecords, values: dict[str, np.ndarray], rows: np.ndarray | None = None) -> dict:
    """``values`` (per episode of ``rec``, or of its ``rows``) split by contact steps and by edges."""
    from experiments.summaries import EDGE_BINS

    take = (lambda a: a) if rows is None else (lambda a: a[rows])  # noqa: E731
    step_order = [_step_label(lo, hi) for lo, hi in CONTACT_STEP_BINS]
    return {"by_contact_steps": split_by(step_bin_labels(take(rec.contact_steps)), step_order, values),
            "by_edges": split_by(edge_bin_labels(take(rec.edges)), list(EDGE_BINS), values)}


def collector_record(rec: EpisodeRecords) -> dict:
    """The JSON record of one collector's episodes."""
    errors = rec.errors()
    values = {**errors, **{f"{f}_spread": np.asarray(rec.fits[f].spread, np.float64) for f in FITS}}
    return {
        "episodes": int(len(rec.xi)),
        "box_touched_fraction": float((rec.contact_steps > 0).mean()),
        "mean_contact_steps": float(rec.contact_steps.mean()),
        "edges_touched_mean": float(rec.edges.mean()),
        "box_top_touched_fraction": float(rec.top.mean()),
        "error": {k: float(v.mean()) for k, v in errors.items()},
        "spread": {f: float(np.mean(rec.fits[f].spread)) for f in FITS},
        "inconsistent_episodes": {f: int((~np.asarray(rec.fits[f].consistent)).sum()) for f in FITS},
        "spheres_dropped": rec.dropped,
        **split_record(rec, values),
    }


def with_identifier_inputs(env: Any, data, inputs: str):
    """``data`` whose states carry the extra per-step inputs ``inputs`` names (module docstring)."""
    import jax
    import jax.numpy as jnp

    from envs.panda_findbox import NUM_JOINTS

    obs, actions = jnp.asarray(data.obs, jnp.float32), jnp.asarray(data.actions, jnp.float32)
    extra = []
    if inputs in ("residual", "residual_hand"):
        nominal = jax.jit(jax.vmap(jax.vmap(env.nominal_next_obs)))(obs[:, :-1], actions)
        extra.append(jnp.concatenate([jnp.zeros_like(obs[:, :1]), obs[:, 1:] - nominal], axis=1))
    if inputs in ("hand", "residual_hand"):
        extra.append(jax.jit(jax.vmap(jax.vmap(env.ee_position_at)))(obs[..., :NUM_JOINTS]))
    return data.replace(obs=jnp.concatenate([obs, *extra], axis=-1)) if extra else data


def identifier_record(plan: SplitPlan, index: int, data, rec: EpisodeRecords) -> dict:
    """The evaluation's xi identifier on this collector's data: its held-out errors after
    ``plan.after`` samples beside the fits', split as the fits are."""
    from domcur_jax.evaluation import sequence_models as sm
    from experiments.evaluate.seed import model_configs, split_episodes
    from experiments.evaluate.settings import TRAIN_FRACTION, default_settings

    sequence_steps = int(data.episode_length)
    base = default_settings(ENV, plan.preset)
    settings = dataclasses.replace(base, identifier_steps=plan.identifier_steps, sequence_steps=sequence_steps,
                                   batch_size=min(base.batch_size, max(1, round(TRAIN_FRACTION * plan.episodes))))
    train, held = split_episodes(plan.seed, index, data, sequence_steps)
    config, _ = model_configs(settings, plan.seed)
    ident = sm.train_identifier(train, config)
    predicted = sm.predict_xi(ident, held)[:, plan.after - 1]
    held_xi = np.asarray(held.xi, np.float64)
    # Each episode draws its own xi, so the held-out episodes are found by it.
    rows = np.array([int(np.flatnonzero(np.all(rec.xi == x, axis=1))[0]) for x in held_xi])
    errors = rec.errors()
    values = {"identifier": np.linalg.norm(predicted - held_xi, axis=-1), **{k: v[rows] for k, v in errors.items()}}
    values["mean_guess"] = np.linalg.norm(np.asarray(train.xi, np.float64).mean(axis=0) - held_xi, axis=-1)
    return {"held_out_episodes": int(len(rows)), "updates_kept": ident.validation.best_step,
            "updates_run": ident.validation.updates_run,
            "error": {k: float(v.mean()) for k, v in values.items()}, **split_record(rec, values, rows)}


def plan_from_args(args) -> SplitPlan:
    import envs
    from domcur_jax.checkpoint import CheckpointError
    from experiments import collectors as registry
    from experiments.configs import presets
    from experiments.evaluate.settings import XI_ERROR_AFTER
    from experiments.run_dir import load_policy, read_run

    if not 0 < args.resolution <= 0.05:
        raise UsageError(f"--resolution must be in (0, 0.05] m, got {args.resolution}")
    preset = presets.get(ENV, args.preset)
    overrides = dict(preset.env_overrides)
    policies = {}
    for raw in args.runs:
        run = read_run(Path(raw), ENV, overrides, registry.policy_methods(ENV))
        if run.method in policies:
            raise UsageError(f"--runs: two runs of method {run.method!r}")
        try:
            policies[run.method] = load_policy(run, ENV, overrides)
        except CheckpointError as error:
            raise UsageError(f"--runs {raw}: {error}") from None
    names = registry.names(ENV)
    unknown = [c for c in args.collectors or [] if c not in names]
    if unknown:
        raise UsageError(f"unknown collector(s) {', '.join(unknown)}; allowed: {', '.join(names)}")
    runnable = [n for n in names if registry.REGISTRY[ENV][n].policy in (None, *policies)]
    chosen = [n for n in names if n in (args.collectors or runnable)]
    missing = [n for n in chosen if n not in runnable]
    if missing:
        raise UsageError(f"collector(s) {', '.join(missing)} need their policy's run directory in --runs")
    if args.identifier_steps and args.episodes < 4:
        raise UsageError(f"--identifier-steps needs --episodes >= 4 (an 80/20 split), got {args.episodes}")
    length = args.episode_length or envs.make(ENV).episode_length
    env = envs.make(ENV, **overrides, episode_length=length)
    return SplitPlan(env=env, collectors=chosen,
                     sources=registry.Sources(policies=policies, random_action_std=preset.train.random_action_std),
                     episodes=args.episodes, seed=args.seed, after=min(XI_ERROR_AFTER[ENV], length),
                     resolution=args.resolution, identifier_steps=args.identifier_steps, preset=preset.name,
                     out=Path(args.out), identifier_inputs=tuple(dict.fromkeys(args.identifier_inputs)))


def markdown(result: dict) -> str:
    labels = result["labels"]
    lines = [f"### findbox Table I split (error after {result['after']} samples, m)", "",
             "| collector | touched | edges | contact points fit | contact flags fit | mean guess |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, r in result["collectors"].items():
        e = r["error"]
        lines.append(f"| {labels[name]} | {r['box_touched_fraction']:.0%} | {r['edges_touched_mean']:.2f} | "
                     f"{e['contact_points']:.4f} | {e['contact_flags']:.4f} | {e['mean_guess']:.4f} |")
    fmt = lambda v: "-" if v is None else f"{v:.4f}"  # noqa: E731
    lines += ["", "| collector | edges | episodes | contact points fit | contact flags fit | identifier (held out) |",
              "|---|---|---:|---:|---:|---:|"]
    for name, r in result["collectors"].items():
        held = r.get("identifier", {}).get("by_edges", {})
        for label, b in r["by_edges"].items():
            ident = held.get(label)
            column = f"{fmt(ident['identifier'])} ({ident['episodes']} ep.)" if ident else "-"
            lines.append(f"| {labels[name]} | {label} | {b['episodes']} | {fmt(b['contact_points'])} | "
                         f"{fmt(b['contact_flags'])} | {column} |")
    return "\n".join(lines + [""])


def execute(plan: SplitPlan) -> dict:
    from benchmarks import common
    from domcur_jax import compilation_cache
    from experiments import collectors as registry
    from experiments.evaluate.seed import collector_key

    compilation_cache.enable()
    t0, meta = time.time(), common.metadata()
    seconds: dict[str, float] = {"collect": 0.0, "fit": 0.0, "identifier": 0.0}
    records = {}
    for index, name in enumerate(registry.names(ENV)):  # the evaluation's keys, whatever the subset
        if name not in plan.collectors:
            continue
        t = time.time()
        data, info = registry.REGISTRY[ENV][name].build(plan.sources)(plan.env, plan.episodes,
                                                                      collector_key(plan.seed, index))
        seconds["collect"] += time.time() - t
        t = time.time()
        rec = episode_records(plan.env, data, info, plan.after, plan.resolution)
        records[name] = collector_record(rec)
        seconds["fit"] += time.time() - t
        if plan.identifier_steps:
            t = time.time()
            by_inputs = {inputs: identifier_record(plan, index, with_identifier_inputs(plan.env, data, inputs), rec)
                         for inputs in plan.identifier_inputs}
            records[name]["identifier"] = by_inputs[plan.identifier_inputs[0]]
            records[name]["identifier_by_inputs"] = by_inputs
            seconds["identifier"] += time.time() - t
            for inputs, r in by_inputs.items():
                print(f"{name}: identifier on {inputs} {r['error']['identifier']:.4f} m "
                      f"(kept {r['updates_kept']} of {r['updates_run']} updates)", flush=True)
        e = records[name]["error"]
        print(f"{name}: contact points fit {e['contact_points']:.4f} m, contact flags fit {e['contact_flags']:.4f} m, "
              f"mean guess {e['mean_guess']:.4f} m", flush=True)
    result = {
        **meta, "env": ENV, "preset": plan.preset, "episodes": plan.episodes, "episode_length": plan.env.episode_length,
        "seed": plan.seed, "after": plan.after, "resolution_m": plan.resolution, "sphere_spacing_m": SPACING,
        "identifier_steps": plan.identifier_steps, "identifier_inputs": list(plan.identifier_inputs),
        "policies": {m: str(r.path) for m, r in plan.sources.policies.items()},
        "labels": {n: registry.label(ENV, n) for n in plan.collectors},
        "notes": ["experiments.evaluate's results.json has no per-episode identifier errors (per_collector."
                  "xi_error_vs_t is a mean over held-out episodes): its Table I cannot be split; --identifier-steps "
                  "trains the evaluation's identifier here instead",
                  "the fits' errors are achievable from the data they read, not floors"],
        "collectors": records, "seconds": {k: round(v, 1) for k, v in seconds.items()},
    }
    common.write_json(plan.out, result)
    print(markdown(result))
    print(f"wrote {plan.out} in {time.time() - t0:.0f} s")
    return result


def build_parser() -> ArgumentParser:
    from benchmarks import common

    p = ArgumentParser(prog="python -m benchmarks.findbox_table1_split", description=__doc__.split("\n\n")[0])
    p.set_defaults(env=ENV)  # prepare_backend sets the XLA:CPU flags MJX needs
    p.add_argument("--runs", nargs="*", default=[], help="experiments.run directories of findbox policies")
    p.add_argument("--collectors", nargs="+", default=None,
                   help="default: every findbox collector that needs no policy, or whose policy --runs gives")
    p.add_argument("--episodes", type=positive_int, default=500, help="per collector (default 500)")
    p.add_argument("--episode-length", type=positive_int, default=None, help="steps (default: the env's 250)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="the evaluation seed whose keys collect")
    p.add_argument("--preset", choices=("cpu", "gpu"), default="cpu", help="env set-up and identifier settings")
    p.add_argument("--resolution", type=float, default=0.005, help="grid spacing of the fits, m (default 0.005)")
    p.add_argument("--identifier-steps", type=non_negative_int, default=0,
                   help="train the evaluation's xi identifier for at most K updates and split its errors too (0: no)")
    p.add_argument("--identifier-inputs", nargs="+", choices=IDENTIFIER_INPUTS, default=["transitions"],
                   help="the identifier's input sets, one training each on the same split (default: transitions)")
    p.add_argument("--out", default=str(common.RESULTS / "findbox_table1_split.json"))
    return p


def main(argv: list[str] | None = None) -> int:
    return run_main(build_parser(), plan_from_args, execute, argv)


if __name__ == "__main__":
    sys.exit(main())
