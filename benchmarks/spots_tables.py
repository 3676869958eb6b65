"""Tables I and II of an ``experiments.evaluate`` run as benchmarks/results/spots_tables.json
(or another env's ``<env>_tables.json`` with ``--out``).

    python -m benchmarks.spots_tables EVAL_DIR/results.json [EVAL_DIR2/results.json ...] --card "CPU 2 cores"
        --code SHA --command "python -m experiments.evaluate ..." [--out benchmarks/results/spots_tables.json]

Several results.json files are one evaluation whose seeds ran as separate commands
(``--first-seed``): the same env, collectors, policies and settings but the seeds, which must
not overlap; their per-seed values are joined in seed order before the mean and std.

Layout: {"card", "date", "code", "command", "table1": {collector: {"mean", "std", "seeds",
"updates_kept", "updates_run"}}, "table2": {...}, "xi_error_after", "next_state_error_after",
"settings"}; "seeds" are the per-seed values, "std" has ddof=1. The date is the results file's
modification day (the day the evaluation ended).
"""
from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path

from benchmarks import common
from experiments.evaluate.tables import spread

TABLES = ("table1", "table2")
PER_SEED = ("values", "updates_kept", "updates_run")  # a table row's per-seed lists
SEED_FIELDS = ("seeds", "first_seed")  # the settings that may differ between the parts of one evaluation


def _seed_numbers(results: dict) -> list[int]:
    s = results["settings"]
    return list(range(s.get("first_seed", 0), s.get("first_seed", 0) + s["seeds"]))


def merge_results(parts: list[dict]) -> dict:
    """One results.json's contents from the ``parts`` of one evaluation run as separate seeds:
    the tables' per-seed lists joined in seed order, mean and std recomputed. Raises ValueError
    naming what differs when the parts are not one evaluation, or when their seeds overlap."""
    parts = sorted(parts, key=lambda r: _seed_numbers(r)[0])
    first = parts[0]

    def same(results: dict) -> dict:  # the settings every part must share
        return {k: v for k, v in results["settings"].items() if k not in SEED_FIELDS}

    for part in parts[1:]:
        for key in ("env", "collectors", "xi_error_after_samples", "next_state_error_after_samples"):
            if part[key] != first[key]:
                raise ValueError(f"results differ in {key}: {first[key]!r} and {part[key]!r}")
        if same(part) != same(first):
            differ = sorted(k for k in same(first) if same(first)[k] != same(part).get(k))
            raise ValueError(f"results differ in settings {', '.join(differ)}: not one evaluation's seeds")
        if {m: p["run"] for m, p in part["policies"].items()} != {m: p["run"] for m, p in first["policies"].items()}:
            raise ValueError("results evaluate different policies")
    seeds = [n for part in parts for n in _seed_numbers(part)]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"results overlap in their evaluation seeds: {seeds}")
    merged = {**first, "settings": {**first["settings"], "seeds": len(seeds), "first_seed": seeds[0]},
              "seed_numbers": seeds}
    for table in TABLES:
        merged[table] = {}
        for name, row in first[table].items():
            joined = {k: [v for part in parts for v in part[table][name][k]] for k in PER_SEED if k in row}
            mean, std = spread(joined["values"])
            merged[table][name] = {**row, **joined, "mean": mean, "std": std}
    return merged


def tables_record(results: dict, card: str, code: str, command: str, date: str) -> dict:
    """The spots_tables.json record of an evaluation's results.json contents."""
    out = {"card": card, "date": date, "code": code, "command": command, "seed_numbers": _seed_numbers(results),
           "xi_error_after": results["xi_error_after_samples"],
           "next_state_error_after": results["next_state_error_after_samples"],
           "settings": results["settings"], "labels": results["labels"]}
    for table in TABLES:
        out[table] = {name: {"mean": row["mean"], "std": row["std"], "seeds": row["values"],
                             **{k: row[k] for k in ("updates_kept", "updates_run") if k in row}}
                      for name, row in results[table].items()}
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="+", help="results.json of the evaluation (several: its seeds run apart)")
    parser.add_argument("--card", required=True)
    parser.add_argument("--code", required=True, help="the commit the evaluation ran")
    parser.add_argument("--command", required=True, help="the evaluation's command line")
    parser.add_argument("--out", default=str(common.RESULTS / "spots_tables.json"))
    args = parser.parse_args(argv)
    paths = [Path(r) for r in args.results]
    date = datetime.date.fromtimestamp(max(path.stat().st_mtime for path in paths)).isoformat()
    try:
        results = merge_results([json.loads(path.read_text()) for path in paths])
    except ValueError as error:
        parser.exit(2, f"error: {error}\n")
    record = tables_record(results, args.card, args.code, args.command, date)
    print(common.write_json(args.out, record))


if __name__ == "__main__":
    main()
