"""The evaluation's tables as Markdown and CSV: mean ± std over seeds, every seed's value in the CSV.

std uses ddof=1 (0 for one seed). A row is (collector name, label, per-seed values).
"""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

Row = tuple[str, str, Sequence[float]]


def spread(values) -> tuple[float, float]:
    """(mean, std with ddof=1; 0 for one value)."""
    v = np.asarray(values, np.float64)
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def _fmt(mean: float, std: float) -> str:
    return f"{mean:.3g} ± {std:.2g}"


def _csv_values(values) -> str:
    return ";".join(f"{v:.6g}" for v in values)


def write_table(path_stem: Path, title: str, column: str, rows: list[Row], metric: str, n: int,
                note: str = "", kept: Mapping[str, Sequence[int]] | None = None, kept_of: int = 0) -> str:
    """Markdown (returned and written to .md) and CSV of one metric, one row per collector.

    ``kept`` (collector -> per-seed update counts of the models behind the values, out of
    ``kept_of``) adds a column; rows without an entry leave it empty."""
    seeds = len(rows[0][2]) if rows else 0
    header, rule = f"| Method | {column} |", "|---|---|"
    if kept is not None:
        header, rule = header + f" updates kept (of {kept_of}) |", rule + "---|"
    lines = [f"### {title}", "", header, rule]
    for name, label, values in rows:
        line = f"| {label} | {_fmt(*spread(values))} |"
        if kept is not None:
            line += f" {', '.join(map(str, kept[name])) if name in kept else '-'} |"
        lines.append(line)
    lines += ["", f"mean ± std over {seeds} seed(s) (std with ddof=1){'; ' + note if note else ''}", ""]
    markdown = "\n".join(lines)
    path_stem.with_suffix(".md").write_text(markdown)
    with open(path_stem.with_suffix(".csv"), "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["collector", "label", "metric", "n", "mean", "std", "seeds", "values"]
                        + (["updates_kept"] if kept is not None else []))
        for name, label, values in rows:
            mean, std = spread(values)
            row = [name, label, metric, n, f"{mean:.6g}", f"{std:.6g}", len(values), _csv_values(values)]
            if kept is not None:
                row.append(";".join(map(str, kept.get(name, ()))))
            writer.writerow(row)
    return markdown


def write_curve_table(path: Path, title: str, rows: list[tuple[str, str, Sequence[Sequence[float]]]],
                      ns: Sequence[int]) -> str:
    """A metric at several n (columns): rows (name, label, values[seed][j] at ns[j]); CSV to
    ``path``, Markdown returned."""
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["collector", "label", "n", "mean", "std", "seeds", "values"])
        for name, label, values in rows:
            values = np.asarray(values)
            for j, count in enumerate(ns):
                mean, std = spread(values[:, j])
                writer.writerow([name, label, count, f"{mean:.6g}", f"{std:.6g}", values.shape[0],
                                 _csv_values(values[:, j])])
    lines = [f"### {title}", "", "| Method | " + " | ".join(f"n={n}" for n in ns) + " |", "|---|" + "---|" * len(ns)]
    for _, label, values in rows:
        values = np.asarray(values)
        lines.append(f"| {label} | " + " | ".join(_fmt(*spread(values[:, j])) for j in range(len(ns))) + " |")
    return "\n".join(lines + [""])
