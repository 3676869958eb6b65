"""Tables I and II of an ``experiments.evaluate --env spots`` run as benchmarks/results/spots_tables.json.

    python -m benchmarks.spots_tables EVAL_DIR/results.json --card "CPU 2 cores" --code SHA
        --command "python -m experiments.evaluate ..." [--out benchmarks/results/spots_tables.json]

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

TABLES = ("table1", "table2")


def tables_record(results: dict, card: str, code: str, command: str, date: str) -> dict:
    """The spots_tables.json record of an evaluation's results.json contents."""
    out = {"card": card, "date": date, "code": code, "command": command,
           "xi_error_after": results["xi_error_after_samples"],
           "next_state_error_after": results["next_state_error_after_samples"],
           "settings": results["settings"], "labels": results["labels"]}
    for table in TABLES:
        out[table] = {name: {"mean": row["mean"], "std": row["std"], "seeds": row["values"],
                             **{k: row[k] for k in ("updates_kept", "updates_run") if k in row}}
                      for name, row in results[table].items()}
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("results", help="results.json of the evaluation")
    p.add_argument("--card", required=True)
    p.add_argument("--code", required=True, help="the commit the evaluation ran")
    p.add_argument("--command", required=True, help="the evaluation's command line")
    p.add_argument("--out", default=str(common.RESULTS / "spots_tables.json"))
    args = p.parse_args(argv)
    path = Path(args.results)
    date = datetime.date.fromtimestamp(path.stat().st_mtime).isoformat()
    record = tables_record(json.loads(path.read_text()), args.card, args.code, args.command, date)
    print(common.write_json(args.out, record))


if __name__ == "__main__":
    main()
