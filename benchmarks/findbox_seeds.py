"""One row per seed of a findbox run: what the findbox claim is judged on.

    python -m benchmarks.findbox_seeds RUN_DIR [--train-seconds S] [--code SHA] [--run N] [--json OUT.json]

Reads ``RUN_DIR/seed*/summary.json`` (``experiments.run --env findbox --seeds ...``), or
``RUN_DIR/summary.json`` of a single run, and writes a list of {"seed", "card", "date", "code", "box_touched_fraction",
"first_contact_step_median", "train_seconds", ...}: the evaluation episodes' share that
touched the box and the median 1-based step of their first contact, beside the random
collector's share on the same xi draws. Run it where the training ran (the card is this
machine's); ``--train-seconds`` is the whole command's wall time (all seeds trained at once);
``--code`` names the commit the run trained at when the checkout has moved on since; ``--run``
numbers repeats of one command (each row gets ``"run"``), and every row says whether the run
was ``deterministic`` (its config.json).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from benchmarks import common


def summary_paths(run_dir: Path) -> list[Path]:
    """The seeds' summaries of a ``--seeds`` run in seed order, or a single run's."""
    seeds = sorted(run_dir.glob("seed*/summary.json"), key=lambda p: int(p.parent.name[4:]))
    return seeds or [p for p in [run_dir / "summary.json"] if p.is_file()]


def rows(run_dir: Path, train_seconds: float | None, code: str | None = None, run: int | None = None) -> list[dict]:
    meta = common.metadata()
    out = []
    for summary_path in summary_paths(run_dir):
        s = json.loads(summary_path.read_text())
        config_path = summary_path.parent / "config.json"
        config = json.loads(config_path.read_text()) if config_path.is_file() else {}
        out.append({
            **({} if run is None else {"run": run}), "deterministic": config.get("deterministic"),
            "seed": s["seed"], "preset": s.get("preset"), "card": meta["card"], "date": meta["date"],
            "code": code or meta["code"], "machine": meta["machine"], "command": meta["command"],
            "trained_by": f"python -m experiments.run --env findbox --preset {s.get('preset')}",
            "box_touched_fraction": s["box_touched_fraction"],
            "first_contact_step_median": s.get("median_steps_to_first_contact"),
            "random_policy_box_touched_fraction": s.get("random_policy_box_touched_fraction"),
            "train_seconds": train_seconds if train_seconds is not None else s["train_seconds"],
            "iterations": s["iterations"], "episodes": s["episodes"],
        })
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(prog="python -m benchmarks.findbox_seeds", description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--train-seconds", type=float, help="wall time of the training command (default: the summaries')")
    p.add_argument("--code", help="the commit the run trained at (default: this checkout's)")
    p.add_argument("--run", type=int, help="which repeat of the command this is (1, 2, ...)")
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args(argv)
    result = rows(args.run_dir, args.train_seconds, args.code, args.run)
    if not result:
        p.error(f"{args.run_dir}: no seed*/summary.json nor summary.json")
    print(json.dumps(result, indent=1))
    if args.json:
        common.write_json(args.json, result)
    return result


if __name__ == "__main__":
    main()
