"""The description of a user's scene: an MJCF plus its unknowns, actuation, observation and costs.

``SceneSpec`` is a typed, frozen, hashable description; ``load_scene(path)`` reads one from a
TOML file (docs/scene.md gives the schema) and ``scene_from_dict`` from the same structure in
Python. This module only checks the *shape* of the description (known keys, types, lengths);
whether the names, fields and indices exist in the MJCF is checked against the compiled model
by ``envs.scene_domain.resolve_scene`` (what ``SceneEnv`` does on construction).

Every problem is a ``SceneError`` (a ValueError) with a one-line message that names the key and
says what is allowed.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

# Tables of the TOML that belong to the experiment tools (training presets, evaluation sizes);
# the environment ignores them.
EXPERIMENT_TABLES = ("presets", "evaluate")
# lax.map suits contact-rich MJX models on the CPU, vmap small ones.
CPU_BATCHING = ("map", "vmap", "map_vmap")


class SceneError(ValueError):
    """A scene description that cannot be used; the message is one line."""


@dataclasses.dataclass(frozen=True)
class Unknown:
    """One block of xi: entries of the MjModel array ``field`` belonging to object ``name``.

    field:    an MjModel / mjx.Model float array, e.g. "geom_friction", "body_mass", "dof_damping".
    name:     the object the row belongs to: a geom, body, joint, ... name (dof_* fields: a joint).
    elements: column indices of a 2-D field (e.g. (0,) for the sliding friction); () for a 1-D one.
    low/high: the uniform range of each entry (one value per element, or one for a 1-D field).
    """

    field: str
    name: str
    elements: tuple[int, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]

    @property
    def size(self) -> int:
        return max(1, len(self.elements))

    def labels(self) -> tuple[str, ...]:
        """Human-readable names of this block's xi entries, e.g. ``geom_friction[puck][0]``."""
        if not self.elements:
            return (f"{self.field}[{self.name}]",)
        return tuple(f"{self.field}[{self.name}][{e}]" for e in self.elements)


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """Everything ``SceneEnv`` needs; see docs/scene.md for each key's meaning."""

    mjcf: str  # path of the MJCF file (TOML: relative to the TOML file)
    unknowns: tuple[Unknown, ...]
    name: str = "scene"
    episode_length: int = 100
    substeps: int = 1  # physics steps per control step (control dt = substeps * MJCF timestep)
    actuators: tuple[str, ...] | None = None  # controlled actuators (None: all of them)
    qpos: bool = True  # observe the whole qpos
    qvel: bool = True  # observe the whole qvel
    sensors: tuple[str, ...] = ()  # named sensors appended to the observation
    contact_geoms: tuple[str, ...] = ()  # contact cost: normal force on contacts touching these
    keyframe: str | None = None  # start state (None: qpos0 and zero velocity)
    qpos_noise: float = 0.0  # uniform +-noise on hinge/slide qpos at reset
    qvel_noise: float = 0.0  # uniform +-noise on every qvel entry at reset
    cpu_batching: str = "map"  # how episodes are batched on the CPU (domcur_jax.batching)

    def __post_init__(self) -> None:
        if not self.unknowns:
            raise SceneError("scene: no [[unknown]] given; xi needs at least one unknown field")
        if self.episode_length < 1:
            raise SceneError(f"scene: episode_length must be >= 1, got {self.episode_length}")
        if self.substeps < 1:
            raise SceneError(f"scene: substeps must be >= 1, got {self.substeps}")
        if self.qpos_noise < 0 or self.qvel_noise < 0:
            raise SceneError(f"scene: [reset] noise must be >= 0, got qpos_noise={self.qpos_noise}, "
                             f"qvel_noise={self.qvel_noise}")
        if self.cpu_batching not in CPU_BATCHING:
            raise SceneError(f"scene: unknown cpu_batching {self.cpu_batching!r}; allowed: {', '.join(CPU_BATCHING)}")
        if not (self.qpos or self.qvel or self.sensors):
            raise SceneError("scene: [observation] observes nothing; set qpos, qvel or sensors")

    @property
    def xi_size(self) -> int:
        return sum(u.size for u in self.unknowns)

    def xi_labels(self) -> tuple[str, ...]:
        return tuple(label for u in self.unknowns for label in u.labels())


# --- parsing -------------------------------------------------------------------------------

_TOP_KEYS = ("name", "mjcf", "episode_length", "substeps", "cpu_batching", "unknown", "actuation", "observation", "costs",
             "reset") + EXPERIMENT_TABLES
_TABLE_KEYS = {
    "unknown": ("field", "name", "elements", "low", "high"),
    "actuation": ("actuators",),
    "observation": ("qpos", "qvel", "sensors"),
    "costs": ("contact_geoms",),
    "reset": ("keyframe", "qpos_noise", "qvel_noise"),
}


def _check_keys(where: str, table: Any, allowed: tuple[str, ...]) -> dict:
    if not isinstance(table, dict):
        raise SceneError(f"scene: {where} must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise SceneError(f"scene: unknown key(s) {', '.join(unknown)} in {where}; allowed: {', '.join(allowed)}")
    return table


def _typed(where: str, value: Any, kind: type | tuple[type, ...], what: str) -> Any:
    # bool is an int in Python; a TOML boolean is never a number here.
    if isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
        raise SceneError(f"scene: {where} must be {what}, got {value!r}")
    if not isinstance(value, kind):
        raise SceneError(f"scene: {where} must be {what}, got {value!r}")
    return value


def _names(where: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise SceneError(f"scene: {where} must be a list of names, got {value!r}")
    return tuple(value)


def _elements(where: str, value: Any) -> tuple[int, ...]:
    """An int, a list of ints, or a "start:stop" slice (stop exclusive)."""
    if isinstance(value, str):
        parts = value.split(":")
        try:
            start, stop = (int(p) for p in parts)
        except ValueError:
            raise SceneError(f"scene: {where} must be an index, a list of indices or \"start:stop\", "
                             f"got {value!r}") from None
        if not 0 <= start < stop:
            raise SceneError(f"scene: {where} {value!r} is an empty or negative slice")
        return tuple(range(start, stop))
    values = value if isinstance(value, list) else [value]
    if not values or not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        raise SceneError(f"scene: {where} must be an index, a list of indices or \"start:stop\", got {value!r}")
    if len(set(values)) != len(values):
        raise SceneError(f"scene: {where} repeats an index: {values}")
    return tuple(values)


def _bounds(where: str, value: Any, size: int) -> tuple[float, ...]:
    values = value if isinstance(value, list) else [value]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise SceneError(f"scene: {where} must be a number or a list of numbers, got {value!r}")
    if len(values) == 1:
        values = values * size
    if len(values) != size:
        raise SceneError(f"scene: {where} has {len(values)} values for {size} element(s)")
    if not all(math.isfinite(v) for v in values):
        raise SceneError(f"scene: {where} must be finite, got {value!r}")
    return tuple(float(v) for v in values)


def _unknown(i: int, table: Any) -> Unknown:
    where = f"[[unknown]] #{i + 1}"
    table = _check_keys(where, table, _TABLE_KEYS["unknown"])
    for key in ("field", "name", "low", "high"):
        if key not in table:
            raise SceneError(f"scene: {where} needs {key!r} (it has {', '.join(sorted(table)) or 'nothing'})")
    field = _typed(f"{where} field", table["field"], str, "a field name such as \"geom_friction\"")
    where = f"[[unknown]] #{i + 1} ({field})"
    name = _typed(f"{where} name", table["name"], str, "an object name")
    elements = _elements(f"{where} elements", table["elements"]) if "elements" in table else ()
    size = max(1, len(elements))
    low, high = _bounds(f"{where} low", table["low"], size), _bounds(f"{where} high", table["high"], size)
    for j, (lo, hi) in enumerate(zip(low, high)):
        if not lo < hi:
            label = f"element {elements[j]}" if elements else "its value"
            raise SceneError(f"scene: {where} of {name!r} has an empty range for {label}: low {lo} must be "
                             f"< high {hi}")
    return Unknown(field=field, name=name, elements=elements, low=low, high=high)


def scene_from_dict(raw: dict, base_dir: str | Path = ".") -> SceneSpec:
    """A ``SceneSpec`` from the TOML structure (relative ``mjcf`` paths are taken from ``base_dir``)."""
    raw = _check_keys("the scene file", raw, _TOP_KEYS)
    if "mjcf" not in raw:
        raise SceneError("scene: the scene file needs mjcf = \"path/to/model.xml\"")
    mjcf = Path(base_dir) / _typed("mjcf", raw["mjcf"], str, "a path")
    unknowns = raw.get("unknown", [])
    if not isinstance(unknowns, list):
        raise SceneError("scene: unknowns are an array of tables: write each as [[unknown]]")
    actuation = _check_keys("[actuation]", raw.get("actuation", {}), _TABLE_KEYS["actuation"])
    observation = _check_keys("[observation]", raw.get("observation", {}), _TABLE_KEYS["observation"])
    costs = _check_keys("[costs]", raw.get("costs", {}), _TABLE_KEYS["costs"])
    reset = _check_keys("[reset]", raw.get("reset", {}), _TABLE_KEYS["reset"])
    number = (int, float)
    return SceneSpec(
        mjcf=str(mjcf.resolve()),
        unknowns=tuple(_unknown(i, u) for i, u in enumerate(unknowns)),
        name=_typed("name", raw.get("name", "scene"), str, "a string"),
        episode_length=_typed("episode_length", raw.get("episode_length", 100), int, "an integer"),
        substeps=_typed("substeps", raw.get("substeps", 1), int, "an integer"),
        cpu_batching=_typed("cpu_batching", raw.get("cpu_batching", "map"), str, "a string"),
        actuators=_names("[actuation] actuators", actuation["actuators"]) if "actuators" in actuation else None,
        qpos=_typed("[observation] qpos", observation.get("qpos", True), bool, "true or false"),
        qvel=_typed("[observation] qvel", observation.get("qvel", True), bool, "true or false"),
        sensors=_names("[observation] sensors", observation.get("sensors", [])),
        contact_geoms=_names("[costs] contact_geoms", costs.get("contact_geoms", [])),
        keyframe=_typed("[reset] keyframe", reset["keyframe"], str, "a keyframe name") if "keyframe" in reset else None,
        qpos_noise=float(_typed("[reset] qpos_noise", reset.get("qpos_noise", 0.0), number, "a number")),
        qvel_noise=float(_typed("[reset] qvel_noise", reset.get("qvel_noise", 0.0), number, "a number")),
    )


def read_toml(path: str | Path) -> dict:
    """The raw TOML of a scene file (SceneError if missing or malformed)."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"scene: no scene file {str(path)!r}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise SceneError(f"scene: {path} is not valid TOML ({error})") from None


def load_scene(path: str | Path) -> SceneSpec:
    """The scene described by the TOML file ``path`` (shape checks only; see the module docstring)."""
    return scene_from_dict(read_toml(path), Path(path).resolve().parent)
