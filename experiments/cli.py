"""What every command-line tool here shares: bad input is one ``error:`` line on stderr and
exit code 2, decided before anything is written."""
from __future__ import annotations

import argparse
import sys
from typing import Any, Callable, NoReturn

USAGE_ERROR = 2


class UsageError(Exception):
    """Bad input found while planning a command (before it writes anything)."""


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse's own errors: one line, exit code 2
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(USAGE_ERROR)


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split())


def run_main(
    parser: argparse.ArgumentParser,
    plan_from_args: Callable[[argparse.Namespace], Any],
    execute: Callable[[Any], Any],
    argv: list[str] | None = None,
    execute_errors: tuple[type[BaseException], ...] = (),
) -> int:
    """Parse, plan (``UsageError`` -> exit 2), execute (``execute_errors`` -> exit 2)."""
    args = parser.parse_args(argv)
    try:
        plan = plan_from_args(args)
    except UsageError as error:
        print(f"error: {_one_line(error)}", file=sys.stderr)
        return USAGE_ERROR
    try:
        execute(plan)
    except execute_errors as error:
        print(f"error: {_one_line(error)}", file=sys.stderr)
        return USAGE_ERROR
    return 0
