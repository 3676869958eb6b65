"""Every dotted name of this repo that docs/*.md and README.md write in backticks resolves: a
module imports and each further part is an attribute of what comes before; ``python -m X``
names a module (or a package with ``__main__``). A name that starts with a module of
``domcur_jax`` (``bkf.ModelConfig``) is read inside ``domcur_jax``. Import only, no JAX computation."""
import importlib
import importlib.util
import pkgutil
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("domcur_jax", "envs", "experiments", "benchmarks")
DOCS = sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]

_FENCE = re.compile(r"^```.*?^```", re.S | re.M)
_SPAN = re.compile(r"`([^`\n]+)`")
_NAME = re.compile(rf"(?:{'|'.join(PACKAGES)})(?:\.[A-Za-z_]\w*)+")
_RUN_MODULE = re.compile(r"python -m ([\w.]+)")
_LIBRARY_MODULES = {m.name for m in pkgutil.iter_modules([str(ROOT / "domcur_jax")])}
_SHORT = re.compile(rf"(?:{'|'.join(sorted(_LIBRARY_MODULES))})(?:\.[A-Za-z_]\w*)+")
_FILE_SUFFIXES = {"json", "jsonl", "md", "png", "py", "toml", "npz"}


def names_in(text: str) -> tuple[set[str], set[str]]:
    """(dotted names, ``python -m`` module names) in the inline backtick spans of markdown text;
    a name that starts inside ``domcur_jax`` comes back with its ``domcur_jax.`` prefix."""
    names, modules = set(), set()
    for span in _SPAN.findall(_FENCE.sub("", text)):
        span = span.strip()
        for module in _RUN_MODULE.findall(span):
            if module.split(".")[0] in PACKAGES:
                modules.add(module)
        name = span.removesuffix("()")
        if _NAME.fullmatch(name):
            names.add(name)
        elif _SHORT.fullmatch(name) and name.rsplit(".", 1)[1] not in _FILE_SUFFIXES:
            names.add(f"domcur_jax.{name}")
    return names, modules


def resolve(name: str) -> object:
    """The object a dotted name stands for: the longest importable module prefix, then getattr."""
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        module_name = ".".join(parts[:cut])
        try:
            obj = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name is None or not (module_name + ".").startswith(e.name + "."):
                raise  # a missing dependency of a module that exists, not a missing module
            continue
        for attr in parts[cut:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(name)


def runnable(module: str) -> bool:
    """``python -m module`` would find a module to run."""
    spec = importlib.util.find_spec(module)
    if spec is None:
        return False
    if spec.submodule_search_locations is not None:
        return importlib.util.find_spec(f"{module}.__main__") is not None
    return True


def _all(kind: int) -> list[tuple[str, str]]:
    found = set()
    for doc in DOCS:
        for name in names_in(doc.read_text())[kind]:
            found.add((doc.relative_to(ROOT).as_posix(), name))
    return sorted(found)


def test_the_docs_name_some_of_this_repo():
    assert len(_all(0)) >= 10 and len(_all(1)) >= 3


@pytest.mark.parametrize(("doc", "name"), _all(0))
def test_dotted_name_resolves(doc, name):
    try:
        resolve(name)
    except (ImportError, AttributeError) as e:
        pytest.fail(f"{doc}: `{name}` does not resolve ({type(e).__name__}: {e})")


@pytest.mark.parametrize(("doc", "module"), _all(1))
def test_python_m_module_exists(doc, module):
    assert runnable(module), f"{doc}: `python -m {module}` names no runnable module"


def test_names_in_reads_spans_and_commands():
    text = ("`domcur_jax.collect.make_collect`, `bkf.BKF`, `config.json`, `lax.map` and"
            " `python -m experiments.run --env spots`\n```\nenvs.no\n```")
    assert names_in(text) == ({"domcur_jax.collect.make_collect", "domcur_jax.bkf.BKF"}, {"experiments.run"})


def test_resolve_fails_on_a_missing_attribute():
    with pytest.raises(AttributeError):
        resolve("domcur_jax.collect.no_such_function")
    with pytest.raises(AttributeError):
        resolve("domcur_jax.no_such_module")
