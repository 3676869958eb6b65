"""One GPU call for findbox: probe the model heads, derive c_f, train seeds, pack results.

    python experiments/gpu/findbox_session.py OUT_DIR [--num-envs 1024] [--iterations 100]
        [--seeds 0 1 2 3] [--probe-pairs 32] [--probe-updates 2000]

1. ``benchmarks/findbox_model_probe.py`` for the affine and the mlp head (pair context);
2. c_f from the mlp probe (``slam_contact_coef``): the smallest contact-cost coefficient
   at which a table contact of SLAM_FORCE newtons costs more than the r_cur a
   table-contact step earns, with a safety factor;
3. ``experiments.run --env findbox --preset gpu --seeds ...`` with that c_f (lean run
   directories: no full checkpoints, a policy export each);
4. everything small (probe JSON, summaries, metrics, figures, policy exports) into
   OUT_DIR/findbox_session.tar.gz.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

SLAM_FORCE = 50.0  # N: a table contact this hard must cost more than it earns
SAFETY = 2.0
RUN_DIR = Path("runs/findbox-gpu-seeds")


def slam_contact_coef(probe: dict, lam: float, floor: float) -> float:
    """c_f with c_f * SLAM_FORCE = SAFETY * lam * (r_cur per table-contact step), at least ``floor``."""
    return max(SAFETY * lam * probe["r_cur_per_step"]["table_contact"] / SLAM_FORCE, floor)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--iterations", type=int, default=100)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    p.add_argument("--probe-pairs", type=int, default=32)
    p.add_argument("--probe-updates", type=int, default=2000)
    p.add_argument("--probe-heads", nargs="+", default=["affine", "mlp"], help="heads to probe (mlp is needed)")
    p.add_argument("--deadline-s", type=float, default=540.0,
                   help="run the Table I evaluation of seed 0's policy only if it can end before this")
    p.add_argument("--evaluation-s", type=float, default=220.0, help="expected seconds of that evaluation")
    args = p.parse_args()
    out = Path(args.out)
    start = time.time()

    from benchmarks import findbox_model_probe
    from experiments import run
    from experiments.configs import presets

    probes = {}
    for head in args.probe_heads:
        probes[head] = findbox_model_probe.main([
            "--prediction", head, "--pairs", str(args.probe_pairs), "--updates", str(args.probe_updates),
            "--json", str(out / f"probe_{head}_pair.json")])
    preset = presets.get("findbox", "gpu").train
    contact_coef = slam_contact_coef(probes["mlp"], preset.curiosity_lambda, preset.contact_cost_coef)
    print(f"[session] c_f = {contact_coef:.4g} per N from the mlp probe's table-contact r_cur")

    parser = run.build_parser()
    plan = run.plan_from_args(parser.parse_args([
        "--env", "findbox", "--preset", "gpu", "--seeds", *map(str, args.seeds), "--checkpoint-every", "0",
        "--num-envs", str(args.num_envs), "--iterations", str(args.iterations), "--out", str(RUN_DIR)]))
    for r in plan.runs:
        r.train_config = dataclasses.replace(r.train_config, contact_cost_coef=contact_coef)
    summary = run.execute(plan)
    (out / "session.json").write_text(json.dumps({"contact_cost_coef": contact_coef, "aggregate": summary},
                                                 indent=2, default=str))
    subprocess.run(["tar", "czf", str(out / "findbox_session.tar.gz"), "--exclude=checkpoints", str(RUN_DIR)],
                   check=True)
    if time.time() - start + args.evaluation_s < args.deadline_s:
        subprocess.run([sys.executable, "-m", "experiments.evaluate", "--env", "findbox", "--preset", "gpu",
                        "--runs", str(RUN_DIR / f"seed{args.seeds[0]}"), "--seeds", "1", "--episodes", "2000",
                        "--evaluator-steps", "1500", "--collectors", "random", "random_reach",
                        "domain_curiosity", "box_reach", "--out", "runs/findbox-gpu-eval"], check=False)
        subprocess.run(["tar", "czf", str(out / "findbox_eval.tar.gz"), "runs/findbox-gpu-eval"], check=False)
    else:
        print(f"[session] no time left for the evaluation ({time.time() - start:.0f} s used)")


if __name__ == "__main__":
    main()
