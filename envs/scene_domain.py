"""xi <-> MjModel fields: where each entry of a scene's xi is written in the MJX model.

``resolve_unknowns`` checks a scene's unknowns against the compiled model and returns
``FieldBlock``s (field, rows, columns, xi slice, range). ``apply_xi(model, blocks, xi)`` is the
shared model with exactly those entries replaced by xi and every other array the same object,
so ``jax.vmap`` over xi batches only the named fields; ``batched_axes`` is the matching
in_axes / out_axes tree (0 on those fields, None elsewhere).

Which fields: the float arrays of ``mjx.Model`` whose rows are objects of one kind, found by
the field's prefix: ``body_`` (bodies), ``jnt_`` (joints), ``dof_`` (degrees of freedom, named
by their joint: all of the joint's dofs get the value), ``geom_``, ``site_``, ``actuator_``,
``tendon_``, ``pair_`` (explicit contact pairs) and ``eq_`` (equality constraints). A 1-D
field (``body_mass``) takes no elements; a 2-D one (``geom_friction``, ``body_pos``) needs the
columns. Constants MuJoCo derives from such fields at compile time (``body_subtreemass``,
``body_invweight0``, ``geom_rbound``, ...) are not recomputed, as when an MjModel is edited
in Python without ``mj_setConst``: a new ``body_mass`` leaves ``body_inertia`` as compiled, and
a geom that grows keeps its broad-phase bounding radius (give the MJCF the largest size).
"""
from __future__ import annotations

import dataclasses
import difflib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from envs.mjx_import import mjx

from envs.mjcf_names import object_id
from envs.scene_spec import SceneError, Unknown

# field prefix -> (object kind whose names index the rows, MjModel attribute with their count)
FIELD_KINDS: dict[str, tuple[mujoco.mjtObj, str]] = {
    "body_": (mujoco.mjtObj.mjOBJ_BODY, "nbody"),
    "jnt_": (mujoco.mjtObj.mjOBJ_JOINT, "njnt"),
    "dof_": (mujoco.mjtObj.mjOBJ_JOINT, "njnt"),
    "geom_": (mujoco.mjtObj.mjOBJ_GEOM, "ngeom"),
    "site_": (mujoco.mjtObj.mjOBJ_SITE, "nsite"),
    "actuator_": (mujoco.mjtObj.mjOBJ_ACTUATOR, "nu"),
    "tendon_": (mujoco.mjtObj.mjOBJ_TENDON, "ntendon"),
    "pair_": (mujoco.mjtObj.mjOBJ_PAIR, "npair"),
    "eq_": (mujoco.mjtObj.mjOBJ_EQUALITY, "neq"),
}


@dataclasses.dataclass(frozen=True)
class FieldBlock:
    """One unknown, resolved: ``model.<field>[rows][:, columns] = xi[start:stop]``."""

    field: str
    rows: tuple[int, ...]  # one row, or every dof of a joint for dof_ fields
    columns: tuple[int, ...]  # () for a 1-D field
    start: int
    stop: int
    low: tuple[float, ...]
    high: tuple[float, ...]


def _prefix(field: str) -> str | None:
    return next((p for p in FIELD_KINDS if field.startswith(p)), None)


def settable_fields(model: mjx.Model, mj_model: mujoco.MjModel, prefix: str | None = None) -> list[str]:
    """Float fields of ``model`` whose rows are objects (of ``prefix``'s kind if given)."""
    out = []
    for f in dataclasses.fields(model):
        p = _prefix(f.name)
        if p is None or (prefix is not None and p != prefix):
            continue
        value = getattr(model, f.name)
        rows = getattr(mj_model, "nv" if p == "dof_" else FIELD_KINDS[p][1])
        if isinstance(value, jax.Array) and jnp.issubdtype(value.dtype, jnp.floating) and value.shape[:1] == (rows,):
            out.append(f.name)
    return out


def _check_field(field: str, where: str, model: mjx.Model, mj_model: mujoco.MjModel) -> str:
    prefix = _prefix(field)
    if prefix is None:
        close = difflib.get_close_matches(field, settable_fields(model, mj_model), n=3)
        hint = f"did you mean {', '.join(close)}? " if close else ""
        raise SceneError(f"scene: {where}: unknown field {field!r}; {hint}unknowns are float fields starting with "
                         f"{', '.join(FIELD_KINDS)} (docs/scene.md)")
    allowed = settable_fields(model, mj_model, prefix)
    if field not in allowed:
        close = difflib.get_close_matches(field, allowed, n=1)
        hint = f"did you mean {close[0]}? " if close else ""
        raise SceneError(f"scene: {where}: unknown field {field!r}; {hint}float {prefix.rstrip('_')} fields: "
                         f"{', '.join(allowed) or 'none in this model'}")
    return prefix


def _rows(prefix: str, row: int, mj_model: mujoco.MjModel, where: str, name: str) -> tuple[int, ...]:
    if prefix != "dof_":
        return (row,)
    dofs = tuple(int(d) for d in np.flatnonzero(mj_model.dof_jntid == row))
    if not dofs:
        raise SceneError(f"scene: {where}: joint {name!r} has no degrees of freedom")
    return dofs


def _columns(unknown: Unknown, shape: tuple[int, ...], where: str) -> tuple[int, ...]:
    if len(shape) == 1:
        if unknown.elements:
            raise SceneError(f"scene: {where}: {unknown.field} has one value per object; give no elements "
                             f"(got {list(unknown.elements)})")
        return ()
    width = int(np.prod(shape[1:]))
    if len(shape) > 2:
        raise SceneError(f"scene: {where}: {unknown.field} has shape {shape}; only 1-D and 2-D fields can be unknowns")
    if not unknown.elements:
        raise SceneError(f"scene: {where}: {unknown.field} has {width} values per object; say which with "
                         f"elements (an index 0..{width - 1}, a list, or \"start:stop\")")
    bad = [e for e in unknown.elements if not 0 <= e < width]
    if bad:
        raise SceneError(f"scene: {where}: element(s) {bad} out of range: {unknown.field} has {width} values per "
                         f"object (elements 0..{width - 1})")
    return unknown.elements


def resolve_unknowns(unknowns: tuple[Unknown, ...], model: mjx.Model, mj_model: mujoco.MjModel
                     ) -> tuple[FieldBlock, ...]:
    """The unknowns as ``FieldBlock``s of ``model``; SceneError (one line) for anything that does
    not exist or does not fit, and for two unknowns writing one entry."""
    blocks, written, start = [], {}, 0
    for i, u in enumerate(unknowns):
        where = f"[[unknown]] #{i + 1} ({u.field})"
        prefix = _check_field(u.field, where, model, mj_model)
        kind, count = FIELD_KINDS[prefix]
        row = object_id(mj_model, kind, u.name, getattr(mj_model, count), where)
        rows = _rows(prefix, row, mj_model, where, u.name)
        columns = _columns(u, tuple(getattr(model, u.field).shape), where)
        for entry in ((u.field, r, c) for r in rows for c in (columns or (None,))):
            if entry in written:
                raise SceneError(f"scene: {where}: {u.field} of {u.name!r} is already an unknown in "
                                 f"[[unknown]] #{written[entry] + 1}")
            written[entry] = i
        blocks.append(FieldBlock(u.field, rows, columns, start, start + u.size, u.low, u.high))
        start += u.size
    return tuple(blocks)


def apply_xi(model: mjx.Model, blocks: tuple[FieldBlock, ...], xi: jax.Array) -> mjx.Model:
    """``model`` with the blocks' entries set from ``xi`` (xi_size,); other arrays untouched."""
    fields: dict[str, jax.Array] = {}
    for b in blocks:
        array = fields.get(b.field, getattr(model, b.field))
        value = jnp.asarray(xi[b.start:b.stop], array.dtype)
        rows = np.asarray(b.rows)
        if b.columns:
            index = np.ix_(rows, np.asarray(b.columns))
            array = array.at[index].set(jnp.broadcast_to(value, (len(b.rows), len(b.columns))))
        else:
            array = array.at[rows].set(value[0])
        fields[b.field] = array
    return model.replace(**fields)


def batched_axes(model: mjx.Model, blocks: tuple[FieldBlock, ...]) -> mjx.Model:
    """in_axes / out_axes tree of a batch of ``apply_xi`` models: 0 on the blocks' fields, else None."""
    axes = jax.tree.map(lambda _: None, model)
    return axes.replace(**{b.field: 0 for b in blocks})


def xi_bounds(blocks: tuple[FieldBlock, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(low, high), each (xi_size,), in xi order."""
    return (np.concatenate([b.low for b in blocks]).astype(np.float32),
            np.concatenate([b.high for b in blocks]).astype(np.float32))
