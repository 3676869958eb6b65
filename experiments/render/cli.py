"""Show what a trained policy does: its evaluation episodes as a video.

    python -m experiments.render RUN_DIR [--episodes 4] [--steps N] [--out FILE.mp4|FILE.gif]
                                 [--stills K] [--width 640] [--height 480]

Replays the run's evaluation (``replay``, through ``experiments.train.summary``: the seed's
fixed evaluation key, the evaluation env and collect) with the policy restored from RUN_DIR
(full checkpoints, or the lean ``policy/`` export of ``--checkpoint-every 0``), so the
episodes, their xi draws included, are those summary.json summarises; it says whether the replay matches summary.json. The first
``--episodes`` episodes are shown one after another, ``--steps + 1`` frames each (the reset and
every step; default: the whole episode), at the env's real time (1 / dt frames per second).

MuJoCo envs (findbox, fetchslide, scene) are drawn by MuJoCo's offscreen renderer
(``frames``), through the OpenGL backend that MUJOCO_GL names; unset, egl where a
libEGL loads (a GPU, or Mesa's CPU renderer), else osmesa (``gl_backend``). With none
available it prints one line saying what to install and exits with 2, writing nothing. spots is
a matplotlib animation (``spots_animation``) and needs no OpenGL.

Writes FILE (default RUN_DIR/episodes.mp4) and, with ``--stills K``, K evenly spaced frames as
PNGs beside it (FILE's stem + ``_frame<index>.png``). Bad input (not a run directory, too many
episodes or steps, another suffix) is one ``error:`` line and exit code 2, before anything is written.
"""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

import envs
from domcur_jax import compilation_cache
from domcur_jax.checkpoint import CheckpointError
from domcur_jax.config import METHODS
from experiments.cli import ArgumentParser, UsageError, non_negative_int, positive_int, run_main
from experiments.render import gl_backend, spots_animation, video
from experiments.render.frames import MujocoFrames, recorder
from experiments.render.replay import replay, report_replay
from experiments.render.video import FORMATS
from experiments.run_dir import TrainedRun, read_record, read_run
from experiments.train.summary import evaluation_env

if TYPE_CHECKING:
    from domcur_jax.collect import Rollout
    from envs.base import Env

MUJOCO_ENVS = ("findbox", "fetchslide", "scene")


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m experiments.render",
                       description="Render a trained policy's evaluation episodes (those of summary.json) as a video.",
                       epilog="OpenGL (findbox, fetchslide, scene): MUJOCO_GL=egl (a GPU, or Mesa's EGL on a CPU) or "
                              "osmesa (CPU); unset: egl where libEGL loads, else osmesa. spots needs none.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="an experiments.run directory (one seed's)")
    p.add_argument("--episodes", type=positive_int, default=4, metavar="N", help="evaluation episodes to show, one after another (default 4)")
    p.add_argument("--steps", type=positive_int, metavar="N", help="show only the first N steps of each episode (default: all)")
    p.add_argument("--out", metavar="FILE", help=f"the video, {' or '.join(FORMATS)} (default RUN_DIR/episodes.mp4)")
    p.add_argument("--stills", type=non_negative_int, default=0, metavar="K", help="also write K evenly spaced frames as PNGs beside the video")
    p.add_argument("--width", type=positive_int, default=640, help="frame width in pixels (MuJoCo envs; default 640)")
    p.add_argument("--height", type=positive_int, default=480, help="frame height in pixels (MuJoCo envs; default 480)")
    return p


@dataclasses.dataclass
class RenderPlan:
    """What to replay (a run's evaluation) and how to draw it."""

    run: TrainedRun  # not loaded yet
    env_name: str
    env_overrides: dict
    seed: int
    eval_episodes: int
    eval_steps: int  # steps of an evaluation episode
    episodes: int
    steps: int
    out: Path
    stills: int
    width: int
    height: int


def plan_from_args(args: argparse.Namespace) -> RenderPlan:
    """Check everything (and, for a MuJoCo env, that OpenGL renders) before loading the policy."""
    path = Path(args.run_dir)
    record = read_record(path, "RUN_DIR")
    env_name, overrides = record["env"], record.get("env_overrides", {})
    _import_mujoco(check_gl=env_name in MUJOCO_ENVS)  # first: MUJOCO_GL is read at this import
    run = read_run(path, env_name, overrides, METHODS, flag="RUN_DIR")
    eval_episodes = int(record.get("eval_episodes", 100))
    if args.episodes > eval_episodes:
        raise UsageError(f"--episodes {args.episodes}: the run evaluated {eval_episodes} episodes; "
                         f"allowed: 1 to {eval_episodes}")
    eval_steps = record.get("eval_steps") or _episode_length(env_name, overrides)
    if args.steps is not None and args.steps > eval_steps:
        raise UsageError(f"--steps {args.steps}: the evaluation episodes have {eval_steps} steps; "
                         f"allowed: 1 to {eval_steps}")
    out = Path(args.out) if args.out else path / "episodes.mp4"
    if out.suffix not in FORMATS:
        raise UsageError(f"--out {out}: unknown video format {out.suffix or '(none)'!r}; allowed: {', '.join(FORMATS)}")
    if not out.parent.is_dir():
        raise UsageError(f"--out {out}: no directory {out.parent}")
    return RenderPlan(run=run, env_name=env_name, env_overrides=overrides, seed=int(record.get("seed", 0)),
                eval_episodes=eval_episodes, eval_steps=eval_steps, episodes=args.episodes,
                steps=args.steps or eval_steps, out=out, stills=args.stills, width=args.width, height=args.height)


def _episode_length(env_name: str, overrides: dict) -> int:
    return envs.make(env_name, **overrides).episode_length


def _import_mujoco(check_gl: bool) -> None:
    """Import mujoco (and mjx, quietly); with ``check_gl`` first render a test frame. A MUJOCO_GL
    mujoco refuses, or no working backend where one is needed, is a UsageError."""
    try:
        if check_gl:
            gl_backend.probe()
        else:  # mujoco reads MUJOCO_GL at this first import (after main's gl_backend.choose()); a bad one is refused
            import mujoco  # noqa: F401  (spots draws without OpenGL, but the envs import mujoco)
    except gl_backend.NoGL as error:
        raise UsageError(str(error)) from None
    except RuntimeError as error:
        raise UsageError(f"{error}; unset MUJOCO_GL or set it to egl or osmesa") from None


def _title(plan: RenderPlan) -> str:
    return f"{plan.env_name} {plan.run.method} seed {plan.seed}: "


def _mujoco_video(plan: RenderPlan, env: Env, rollout: Rollout) -> tuple[int, list[Path]]:
    xi = np.asarray(rollout.xi)
    recorded = {k: np.asarray(v) for k, v in rollout.recorded.items()}
    frames = MujocoFrames(env, plan.width, plan.height)

    def labelled():
        for b in range(plan.episodes):
            xi_text = ", ".join(f"{v:.3g}" for v in xi[b])
            for t, frame in enumerate(frames.episode(recorded, b, xi[b], plan.steps)):
                yield video.label(frame, f"{_title(plan)}episode {b + 1}/{plan.episodes}  t = {t}/{plan.steps}  "
                                         f"xi = ({xi_text})")

    try:
        return video.write(labelled(), plan.out, 1.0 / env.dt, plan.episodes * (plan.steps + 1), plan.stills)
    finally:
        frames.close()


def execute(plan: RenderPlan) -> dict:
    """Replay the evaluation, compare it with summary.json, write the video and stills."""
    compilation_cache.enable()
    mujoco_env = plan.env_name in MUJOCO_ENVS
    env = evaluation_env(envs.make(plan.env_name, **plan.env_overrides), plan.eval_steps)
    record = None
    if mujoco_env:
        record = recorder(env)
    print(f"[domcur-jax] replaying {plan.eval_episodes} evaluation episodes of {plan.run.path} ...", flush=True)
    rollout = replay(plan.run, plan.env_name, plan.env_overrides, plan.seed, plan.eval_episodes,
                     plan.eval_steps, record)
    report_replay(rollout, plan.run.path)
    if mujoco_env:
        count, stills = _mujoco_video(plan, env, rollout)
    else:
        obs = np.asarray(rollout.obs)[:, : plan.episodes]
        count, stills = spots_animation.write(env, obs, np.asarray(rollout.xi)[: plan.episodes], plan.out,
                                              fps=1.0 / env.dt, steps=plan.steps, stills=plan.stills,
                                              title=_title(plan))
    print(f"[domcur-jax] wrote {plan.out} ({count} frames: {plan.episodes} episodes x {plan.steps + 1})")
    for path in stills:
        print(f"[domcur-jax] still: {path}")
    return {"frames": count, "out": str(plan.out), "stills": [str(p) for p in stills]}


def main(argv: list[str] | None = None) -> int:
    gl_backend.choose()  # MUJOCO_GL must be set before mujoco is first imported (plan_from_args)
    return run_main(build_parser(), plan_from_args, execute, argv, execute_errors=(CheckpointError,))
