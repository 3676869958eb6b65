"""What every command-line tool here shares: bad input is one ``error:`` line on stderr and
exit code 2, decided before anything is written (the argparse types ``positive_int`` and
``non_negative_int``, the ``new_output_dir`` check); a long run asked to stop (SIGINT,
SIGTERM) finishes its current step, saves, says how to continue and exits with 130; a run
whose files cannot be written (disk full, quota, permissions) says so in one line and exits
with 74."""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any, Callable, NoReturn

import envs
from domcur_jax import xla_cpu, xla_flags

USAGE_ERROR = 2
INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a Ctrl-C'd command
WRITE_FAILED = 74  # EX_IOERR of sysexits.h: an output file could not be written


class UsageError(Exception):
    """Bad input found while planning a command (before it writes anything)."""


class Stopped(Exception):
    """A run stopped on request with its state saved; the message says how to continue."""


class WriteFailed(Exception):
    """A run stopped because a file could not be written; the one-line message says which,
    where, why and how to continue."""


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse's own errors: one line, exit code 2
        # A value our types refuse reads "--flag must be ...", as the planners' checks do.
        message = re.sub(r"^argument (\S+): (must be )", r"\1 \2", message)
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(USAGE_ERROR)


def _bounded_int(text: str, low: int, words: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be {words}, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse type of a count: an integer >= 1."""
    return _bounded_int(text, 1, "a positive integer")


def non_negative_int(text: str) -> int:
    """argparse type of an integer >= 0 (a seed, a count that may be zero)."""
    return _bounded_int(text, 0, ">= 0")


def new_output_dir(out: Path, occupied: Callable[[Path], str] | None = None) -> Path:
    """``out`` if a command may write its results there (``--out``): a new or empty directory,
    never one holding earlier results. ``occupied(out)`` words the refusal of a non-empty
    ``out`` (default: "exists and is not empty; choose a new directory")."""
    for parent in out.parents:
        if parent.exists() and not parent.is_dir():
            raise UsageError(f"--out {out}: {parent} is a file, not a directory")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        why = occupied(out) if occupied else "exists and is not empty; choose a new directory"
        raise UsageError(f"--out {out} {why}")
    _check_writable(out)
    return out


def _check_writable(out: Path) -> None:
    """Refuse an ``out`` whose nearest existing folder cannot take a new entry (by trying it:
    permission bits say nothing for root, nor about read-only or virtual file systems)."""
    existing = next(p for p in (out, *out.parents) if p.exists())
    try:
        tempfile.TemporaryDirectory(dir=existing).cleanup()
    except OSError as error:
        raise UsageError(f"--out {out}: cannot write in {existing} ({error.strerror or error})") from None


def one_line(error: BaseException) -> str:
    """The error's message as one line."""
    return " ".join(str(error).split())


class StopRequest:
    """The first SIGINT or SIGTERM sets ``requested`` (a loop checks it between steps); a
    second one exits at once with code 130.

    ``run(fn)`` runs ``fn`` in a worker thread while the main thread waits, because Python
    runs signal handlers only in the main thread and only between bytecodes: a main thread
    blocked in a compile or a device call would not see the second Ctrl-C until it ends."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self._event = threading.Event()

    @property
    def requested(self) -> bool:
        return self._event.is_set()

    def _first(self, signum: int, frame: Any) -> None:
        print(f"\n[domcur-jax] {signal.Signals(signum).name}: stopping after the current iteration "
              "(again to quit at once, without saving it)", file=sys.stderr, flush=True)
        self._event.set()
        for s in self.SIGNALS:
            signal.signal(s, self._second)

    def _second(self, signum: int, frame: Any) -> None:
        os._exit(INTERRUPTED)

    def run(self, fn: Callable[[], Any]) -> Any:
        outcome: dict[str, Any] = {}

        def work() -> None:
            try:
                outcome["value"] = fn()
            except BaseException as error:  # re-raised in the main thread
                outcome["error"] = error

        previous = {s: signal.signal(s, self._first) for s in self.SIGNALS}
        try:
            worker = threading.Thread(target=work, name="run", daemon=True)
            worker.start()
            while worker.is_alive():
                worker.join(0.1)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
        if "error" in outcome:
            raise outcome["error"]
        return outcome.get("value")


def _recorded(args: argparse.Namespace) -> dict | None:
    """The config.json of the run a command continues (``--resume``) or replays (``run_dir``):
    the directory's own or its first seed's; None when there is none or it cannot be read."""
    for attr in ("resume", "run_dir"):
        path = getattr(args, attr, None)
        if not path:
            continue
        configs = [Path(path) / "config.json", *sorted(Path(path).glob("seed*/config.json"))]
        for config in configs:
            try:
                record = json.loads(config.read_text())
            except (OSError, ValueError):
                continue
            if isinstance(record, dict):
                return record
    return None


def named_env(args: argparse.Namespace) -> str | None:
    """The environment a command's arguments name: ``--env``, or the env of the run directory
    it continues (``--resume``) or replays (``run_dir``); None when that cannot be read (the
    planner then reports the bad input)."""
    if getattr(args, "env", None):
        return args.env
    env = (_recorded(args) or {}).get("env")
    return env if isinstance(env, str) else None


# --help of --deterministic (experiments.run, experiments.evaluate; each adds what it records)
DETERMINISTIC_HELP = ("XLA's deterministic GPU operations (domcur_jax.xla_flags): the same command and seed on the "
                      "same card give the same results, at a cost in speed (docs/usage.md, 'Reproducible GPU runs'); "
                      "no effect on a CPU, whose runs repeat exactly anyway")


def asks_deterministic(args: argparse.Namespace) -> bool:
    """Whether a command runs with XLA's deterministic operations: ``--deterministic``, or the
    run it continues or replays recorded ``deterministic: true``. A resume that would turn it
    on is refused (a resumed run is the same run)."""
    given = bool(getattr(args, "deterministic", False))
    recorded = (_recorded(args) or {}).get("deterministic")
    if given and recorded is False and getattr(args, "resume", None):
        raise UsageError(f"--resume {args.resume}: --deterministic conflicts with the run's deterministic false "
                         "(config.json); only --iterations may change")
    return given or recorded is True


def prepare_backend(env_name: str | None, deterministic: bool = False) -> None:
    """Before JAX starts: XLA's deterministic operations if asked (``domcur_jax.xla_flags``;
    a UsageError if XLA_FLAGS turns them off) and the XLA:CPU flags MJX physics needs
    (``domcur_jax.xla_cpu``)."""
    if deterministic:
        try:
            xla_flags.use_deterministic_flags()
        except ValueError as error:
            raise UsageError(str(error)) from None
    try:
        mjx = env_name is not None and envs.env_class(env_name).uses_mjx
    except (ValueError, ImportError, RuntimeError):  # an unknown env, or mujoco refusing MUJOCO_GL: the tool says so
        return
    if mjx:
        xla_cpu.use_mjx_flags()


def run_main(
    parser: argparse.ArgumentParser,
    plan_from_args: Callable[[argparse.Namespace], Any],
    execute: Callable[..., Any],
    argv: list[str] | None = None,
    execute_errors: tuple[type[BaseException], ...] = (),
    interruptible: bool = False,
) -> int:
    """Parse, plan (``UsageError`` -> exit 2), execute (``execute_errors`` -> exit 2).

    ``interruptible``: ``execute(plan, stop=StopRequest)`` runs under ``StopRequest.run``;
    when it raises ``Stopped`` its message goes to stderr and the exit code is 130;
    ``WriteFailed`` is one ``error:`` line and exit code 74."""
    args = parser.parse_args(argv)
    try:
        prepare_backend(named_env(args), asks_deterministic(args))
        plan = plan_from_args(args)
    except UsageError as error:
        print(f"error: {one_line(error)}", file=sys.stderr)
        return USAGE_ERROR
    try:
        if interruptible:
            stop = StopRequest()
            stop.run(lambda: execute(plan, stop=stop))
        else:
            execute(plan)
    except execute_errors as error:
        print(f"error: {one_line(error)}", file=sys.stderr)
        return USAGE_ERROR
    except Stopped as stopped:
        print(f"[domcur-jax] {stopped}", file=sys.stderr)
        return INTERRUPTED
    except WriteFailed as failed:
        print(f"error: {one_line(failed)}", file=sys.stderr, flush=True)
        return WRITE_FAILED
    return 0
