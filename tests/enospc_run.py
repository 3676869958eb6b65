"""``python tests/enospc_run.py WHERE ARGS...``: experiments.run ARGS with a full disk
(OSError ENOSPC) injected at one writer. WHERE: ``checkpoint:N`` (orbax's commit of
checkpoints/N, in its background thread), ``policy`` (the policy export's commit) or
``metrics:N`` (the N-th metrics.jsonl line)."""
import errno
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def full_disk(path: object) -> OSError:
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))


def inject(where: str) -> None:
    kind, _, n = where.partition(":")
    if kind in ("checkpoint", "policy"):
        from orbax.checkpoint._src.path import atomicity

        finalize = atomicity.AtomicRenameTemporaryPath.finalize
        parent = "checkpoints" if kind == "checkpoint" else "policy"

        async def failing_finalize(self):
            final = Path(str(self._final_path))
            if final.parent.name == parent and (not n or final.name == n):
                raise full_disk(self._tmp_path)  # after the arrays are written, before the rename
            return await finalize(self)

        atomicity.AtomicRenameTemporaryPath.finalize = failing_finalize
    elif kind == "metrics":
        from experiments.train import files

        class FullAfter:
            def __init__(self, f, lines):
                self._f, self._left = f, lines

            def write(self, text):
                self._left -= 1
                if self._left <= 0:
                    raise full_disk(self._f.name)
                return self._f.write(text)

            def __getattr__(self, name):
                return getattr(self._f, name)

        def open_(path, *args, **kwargs):
            f = open(path, *args, **kwargs)
            return FullAfter(f, int(n)) if str(path).endswith("metrics.jsonl") else f

        files.open = open_  # module global: shadows the builtin inside experiments.train.files
    else:
        raise SystemExit(f"unknown WHERE {where!r}")


if __name__ == "__main__":
    inject(sys.argv[1])
    from experiments import run

    sys.exit(run.main(sys.argv[2:]))
