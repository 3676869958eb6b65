"""Where a findbox episode's contacts put the box, without a learned identifier: the faces of
the box the robot touched, and the box positions consistent with the robot's geometry over
the episode (a grid posterior), whose error is one an identifier reading those data could reach.

Faces
-----
``FACES`` = +x, -x, +y, -y (the four side faces, ``SIDE_FACES``) and the top. A contact on a
side face pins one coordinate of xi (to within the other's 0.2 m face width); the top pins xi
to a 0.2 m square, not one coordinate to a line, so ``edges_touched`` counts the side faces
only and the top is reported beside it. ``touched_faces`` puts a contact point on every face
whose plane it lies within ``FACE_TOL`` of (inside the face's extent): a point on a vertical
edge of the box is on two faces, as it should be (it pins both coordinates).

Host side (MuJoCo's C kinematics and collision of the env's own model; no MJX stepping)
-----------------------------------------------------------------------------------
``box_contact_points`` reads the robot-box contacts of recorded configurations with the box at
xi: every penetrating contact, else the nearest one within ``CONTACT_SEARCH``, since a step's
contact force is averaged over its substeps and its end state may just have left the box.
``robot_spheres`` turns the arm's colliding capsules into chains of spheres on their axes
(``spacing`` apart): the union lies inside the capsules, so a sphere's distance to the box
over-states the capsule's by at most ``spacing / 2``.

The fit (pure JAX, vectorised over episodes: ``fit_box``)
-------------------------------------------------------
The prior is uniform over xi's range, sampled on a grid (``FitGrid``, points ``resolution``
apart, ends included). ``Evidence`` holds two kinds of constraint per episode, on the signed
distance sd of a sphere (centre c, radius r) to the box at xi (negative inside):

- touch groups (the steps with contact): the nearest valid member has
  -depth <= sd - r <= reach (the robot touched the box then, somewhere among the members);
- free groups (every state): each valid member has sd - r >= -depth (the robot is not inside).

A grid point is feasible if it breaks no constraint; the violation is the summed squares of
the breaches. With the constraints exact and the prior flat, the posterior is uniform over the
feasible points. ``estimate`` is its geometric median (the estimate of least expected Euclidean
error, Table I's metric); ``spread`` is that expected error under the posterior. Where no point
is feasible (tolerances too tight for the data) the least-squares points (least violation)
stand in, and ``consistent`` says so.

Two sets of evidence from recorded episodes: ``point_evidence`` (where the arm touched: the
contact points, each on the box's surface) and ``surface_evidence`` (only when: at each
contact step some part of the arm at the surface); both with ``free_groups`` (the arm's
spheres outside the box at every state). The fit reads geometry only: a collector whose
actions depend on xi itself (box reach, which knows it) carries xi in its actions too, and
an identifier can do far better on its data than this fit.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

FACES = ("+x", "-x", "+y", "-y", "top")
SIDE_FACES = 4  # FACES[:4]
FACE_TOL = 0.005  # m: a contact point this close to a face's plane is on that face
CONTACT_SEARCH = 0.05  # m: how far from the box a configuration's nearest robot part is still reported
MAX_POINTS = 4  # robot-box contact points kept per configuration (deepest first)
WEISZFELD_ITERATIONS = 64
GROUP_BATCH = 16  # constraint groups evaluated on the grid at once


# --- faces -----------------------------------------------------------------------------


def touched_faces(points, box_xy, half_size: float, valid=None, tol: float = FACE_TOL) -> np.ndarray:
    """(..., 5) bool: which of ``FACES`` each contact point ``points (..., 3)`` lies on, for the box
    of half-size ``half_size`` standing on the table at ``box_xy`` (broadcast against points'
    leading axes); ``valid (...)`` masks padding."""
    points = np.asarray(points, np.float64)
    box_xy = np.asarray(box_xy, np.float64)
    centre = np.concatenate([np.broadcast_to(box_xy, points.shape[:-1] + (2,)),
                             np.full(points.shape[:-1] + (1,), half_size)], axis=-1)
    d = points - centre
    s = np.abs(d) - half_size  # per axis: > 0 beyond the face planes, < 0 between them
    within = np.all(s <= tol, axis=-1, keepdims=True)  # inside the box grown by tol
    on_plane = (s >= -tol) & within  # (..., 3)
    positive = d > 0
    faces = np.stack([on_plane[..., 0] & positive[..., 0], on_plane[..., 0] & ~positive[..., 0],
                      on_plane[..., 1] & positive[..., 1], on_plane[..., 1] & ~positive[..., 1],
                      on_plane[..., 2] & positive[..., 2]], axis=-1)
    if valid is not None:
        faces &= np.asarray(valid, bool)[..., None]
    return faces


def episode_faces(faces) -> np.ndarray:
    """(N, 5) bool: the faces touched at any step of each episode, from ``faces (N, ..., 5)``."""
    faces = np.asarray(faces, bool)
    return faces.reshape(faces.shape[0], -1, faces.shape[-1]).any(axis=1)


def edges_touched(faces) -> np.ndarray:
    """(N,) int: how many distinct side faces each episode touched (``faces (N, ..., 5)``)."""
    return episode_faces(faces)[:, :SIDE_FACES].sum(axis=1)


# --- host geometry of recorded configurations ------------------------------------------


@dataclasses.dataclass(frozen=True)
class _HostModel:
    model: Any  # mujoco.MjModel: a copy of the env's, the box given CONTACT_SEARCH of margin
    data: Any
    box: int
    robot: np.ndarray  # (ngeom,) bool
    box_z: float


@functools.lru_cache(maxsize=4)
def _host_model(env: Any) -> _HostModel:
    import mujoco  # mujoco reads MUJOCO_GL at import: not at a tool's start

    from envs.panda_findbox import ROBOT_GEOMS  # imports mujoco too

    model = copy.deepcopy(env.mj_model)  # the env's own model is shared: never edit it
    box = model.geom("box").id
    model.geom_margin[box] = CONTACT_SEARCH
    robot = np.zeros(model.ngeom, bool)
    robot[[model.geom(n).id for n in ROBOT_GEOMS]] = True
    return _HostModel(model, mujoco.MjData(model), box, robot, float(env.box_half_size))


def box_contact_points(env: Any, qpos, xi, at, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, S, P, 3), valid (N, S, P)): the robot-box contact points of configurations
    ``qpos (N, S, 7)`` where ``at (N, S)``, with episode n's box at ``xi[n]``: every penetrating
    contact (deepest first, at most ``max_points``), else the nearest one within CONTACT_SEARCH."""
    import mujoco  # mujoco reads MUJOCO_GL at import: not at a tool's start

    host = _host_model(env)
    qpos, xi, at = np.asarray(qpos, np.float64), np.asarray(xi, np.float64), np.asarray(at, bool)
    points = np.zeros(at.shape + (max_points, 3))
    valid = np.zeros(at.shape + (max_points,), bool)
    m, d = host.model, host.data
    for n, s in zip(*np.nonzero(at)):
        d.qpos[:] = qpos[n, s]
        d.mocap_pos[0] = (xi[n, 0], xi[n, 1], host.box_z)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        found = [(c.dist, c.pos.copy()) for c in d.contact[:d.ncon]
                 if host.box in (c.geom[0], c.geom[1]) and (host.robot[c.geom[0]] or host.robot[c.geom[1]])]
        if not found:
            continue
        found.sort(key=lambda c: c[0])
        inside = [c for c in found if c[0] < 0] or found[:1]
        for k, (_, pos) in enumerate(inside[:max_points]):
            points[n, s, k], valid[n, s, k] = pos, True
    return points, valid


def robot_spheres(env: Any, qpos, spacing: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """(centres (N, S, K, 3), radii (K,)): the env's colliding capsules at ``qpos (N, S, 7)`` as
    spheres of the capsule's radius at most ``spacing`` apart along each axis (ends included)."""
    import mujoco  # mujoco reads MUJOCO_GL at import: not at a tool's start

    m = env.mj_model
    d = mujoco.MjData(m)
    geoms = np.array([m.geom(n).id for n in env.colliding_geoms])
    offsets, radii, owner = [], [], []
    for i, g in enumerate(geoms):
        half = float(m.geom_size[g, 1])
        count = max(2, int(np.ceil(2 * half / spacing)) + 1)
        offsets.append(np.linspace(-half, half, count))
        radii.append(np.full(count, m.geom_size[g, 0]))
        owner.append(np.full(count, i))
    offsets, radii, owner = np.concatenate(offsets), np.concatenate(radii), np.concatenate(owner)
    qpos = np.asarray(qpos, np.float64)
    flat = qpos.reshape(-1, qpos.shape[-1])
    pos = np.empty((flat.shape[0], len(geoms), 3))
    axis = np.empty((flat.shape[0], len(geoms), 3))
    for i, q in enumerate(flat):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        pos[i] = d.geom_xpos[geoms]
        axis[i] = d.geom_xmat[geoms].reshape(-1, 3, 3)[:, :, 2]  # a capsule's axis is its local z
    centres = pos[:, owner] + offsets[None, :, None] * axis[:, owner]
    return centres.reshape(qpos.shape[:-1] + centres.shape[1:]).astype(np.float32), radii.astype(np.float32)


# --- the fit ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FitGrid:
    """The candidate box positions: a product grid over xi's range, ``resolution`` apart, ends included."""

    x_range: tuple[float, float]
    y_range: tuple[float, float]
    resolution: float = 0.005

    def __post_init__(self):
        if not self.resolution > 0:
            raise ValueError(f"resolution must be > 0, got {self.resolution}")
        for name in ("x_range", "y_range"):
            low, high = getattr(self, name)
            if not low <= high:
                raise ValueError(f"{name} must be (low, high) with low <= high, got {(low, high)}")

    @classmethod
    def of_env(cls, env: Any, resolution: float = 0.005) -> FitGrid:
        return cls(tuple(env.box_x_range), tuple(env.box_y_range), resolution)

    def _axis(self, low: float, high: float) -> np.ndarray:
        return np.linspace(low, high, int(round((high - low) / self.resolution)) + 1)

    @property
    def xs(self) -> np.ndarray:
        return self._axis(*self.x_range)

    @property
    def ys(self) -> np.ndarray:
        return self._axis(*self.y_range)


class Evidence(NamedTuple):
    """One batch of episodes' constraints (module docstring), padded; E episodes, M touch groups
    of K members, S free groups of L members."""

    touch: jax.Array  # (E, M, K, 3) sphere centres
    touch_radius: jax.Array  # (E, M, K)
    touch_valid: jax.Array  # (E, M, K) bool; a group without a valid member constrains nothing
    touch_reach: jax.Array  # (E, M) how far outside the box the nearest member may be
    touch_depth: jax.Array  # (E, M) how far into the box it may be
    free: jax.Array  # (E, S, L, 3)
    free_radius: jax.Array  # (E, S, L)
    free_valid: jax.Array  # (E, S, L) bool
    free_depth: jax.Array  # (E, S) how far into the box any member may be


class BoxFit(NamedTuple):
    estimate: jax.Array  # (E, 2) geometric median of the feasible grid points
    spread: jax.Array  # (E,) mean distance of the feasible points from the estimate
    feasible_points: jax.Array  # (E,) int
    consistent: jax.Array  # (E,) bool: some grid point breaks no constraint
    violation: jax.Array  # (E,) the least violation over the grid (0 where consistent)


def _signed_distance(centres: jax.Array, xs: jax.Array, ys: jax.Array, half: float) -> jax.Array:
    """(..., X, Y) signed distance of points ``centres (..., 3)`` to the box at every grid point
    (separable in x and y: each axis's term is computed on its own axis of the grid)."""
    qx = jnp.abs(centres[..., 0, None, None] - xs[:, None]) - half
    qy = jnp.abs(centres[..., 1, None, None] - ys[None, :]) - half
    qz = jnp.broadcast_to(jnp.abs(centres[..., 2, None, None] - half) - half, qx.shape[:-2] + (1, 1))
    outside = jnp.sqrt(jnp.maximum(qx, 0) ** 2 + jnp.maximum(qy, 0) ** 2 + jnp.maximum(qz, 0) ** 2)
    inside = jnp.minimum(jnp.maximum(jnp.maximum(qx, qy), qz), 0)
    return outside + inside


def _nearest_gap(centres, radii, valid, xs, ys, half):
    """(X, Y) the least sd - r over one group's valid members; inf where it has none."""
    gap = _signed_distance(centres, xs, ys, half) - radii[:, None, None]
    return jnp.min(jnp.where(valid[:, None, None], gap, jnp.inf), axis=0)


def _violation(ev: Evidence, xs: jax.Array, ys: jax.Array, half: float) -> jax.Array:
    """(X, Y) summed squared breaches of one episode's constraints, GROUP_BATCH groups at a time
    (a group's members on the whole grid are the largest array)."""
    relu = jax.nn.relu

    def touch(group):
        centres, radii, valid, reach, depth = group
        nearest = _nearest_gap(centres, radii, valid, xs, ys, half)
        return jnp.where(valid.any(), relu(nearest - reach) ** 2 + relu(-depth - nearest) ** 2, 0.0)

    def free(group):
        centres, radii, valid, depth = group
        deepest = _nearest_gap(centres, radii, valid, xs, ys, half)
        return jnp.where(valid.any(), relu(-depth - deepest) ** 2, 0.0)

    touched = jax.lax.map(touch, (ev.touch, ev.touch_radius, ev.touch_valid, ev.touch_reach, ev.touch_depth),
                          batch_size=GROUP_BATCH)
    cleared = jax.lax.map(free, (ev.free, ev.free_radius, ev.free_valid, ev.free_depth), batch_size=GROUP_BATCH)
    return touched.sum(axis=0) + cleared.sum(axis=0)


def _geometric_median(points: jax.Array, weights: jax.Array) -> jax.Array:
    """Weiszfeld's iteration from the weighted mean of ``points (G, 2)``."""
    start = (weights[:, None] * points).sum(axis=0) / weights.sum()

    def step(estimate, _):
        inverse = weights / jnp.maximum(jnp.linalg.norm(points - estimate, axis=-1), 1e-9)
        return (inverse[:, None] * points).sum(axis=0) / inverse.sum(), None

    return jax.lax.scan(step, start, None, length=WEISZFELD_ITERATIONS)[0]


@functools.partial(jax.jit, static_argnames=("grid", "half_size", "batch_size"))
def fit_box(evidence: Evidence, grid: FitGrid, half_size: float, batch_size: int | None = None) -> BoxFit:
    """The grid posterior of every episode in ``evidence`` (module docstring); ``batch_size``
    episodes at a time (None: all at once). Every tolerance is widened by the grid's own error,
    resolution / sqrt(2) (the farthest any xi lies from a grid point; a sphere's distance to the
    box moves no more than the box does), so the grid point nearest a consistent xi stays feasible."""
    xs, ys = jnp.asarray(grid.xs, jnp.float32), jnp.asarray(grid.ys, jnp.float32)
    cells = jnp.stack(jnp.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    slack = grid.resolution / np.sqrt(2)
    evidence = evidence._replace(touch_reach=evidence.touch_reach + slack, touch_depth=evidence.touch_depth + slack,
                                 free_depth=evidence.free_depth + slack)

    def one(ev: Evidence) -> BoxFit:
        violation = _violation(ev, xs, ys, half_size).reshape(-1)
        least = violation.min()
        weights = (violation <= least).astype(jnp.float32)  # the feasible points where any (least = 0)
        estimate = _geometric_median(cells, weights)
        spread = (weights * jnp.linalg.norm(cells - estimate, axis=-1)).sum() / weights.sum()
        return BoxFit(estimate, spread, (violation == 0).sum(), least == 0, least)

    return jax.lax.map(one, evidence, batch_size=batch_size)


# --- evidence from recorded episodes ----------------------------------------------------

POINT_REACH = 0.005  # m: a contact point (the middle of the penetration) lies this close to the box's surface
MAX_PENETRATION = 0.02  # m: how deep the arm may be in the box at a state next to a contact step
FREE_SLACK = 0.002  # m: ... and at any other state (a contact leaving the box may pass without a force)


def _region_gap(centres: np.ndarray, radii: np.ndarray, grid: FitGrid, half: float) -> np.ndarray:
    """(...) distance from each sphere to the union of every box the grid allows (<= its distance
    to any one of them): a sphere farther than a constraint's tolerance never binds it."""
    low = np.array([grid.x_range[0] - half, grid.y_range[0] - half, 0.0])
    high = np.array([grid.x_range[1] + half, grid.y_range[1] + half, 2 * half])
    outside = np.maximum(np.maximum(low - centres, centres - high), 0.0)
    return np.linalg.norm(outside, axis=-1) - radii


def _compact(centres: np.ndarray, radii: np.ndarray, keep: np.ndarray, members: int):
    """Per group (axis -2 of centres), the ``members`` kept spheres nearest first; (centres, radii,
    valid, how many groups had more kept spheres than ``members``)."""
    order = np.argsort(np.where(keep, 0, 1), axis=-1, kind="stable")[..., :members]
    take = lambda x: np.take_along_axis(x, order, axis=-1)  # noqa: E731
    c = np.take_along_axis(centres, order[..., None], axis=-2)
    return c, take(radii), take(keep), int((keep.sum(axis=-1) > members).sum())


def free_groups(spheres: np.ndarray, radii: np.ndarray, contact: np.ndarray, grid: FitGrid, half: float,
                members: int = 48) -> tuple[tuple[np.ndarray, ...], int]:
    """The free constraints of states 0..T of episodes with robot ``spheres (N, T+1, K, 3)``
    (``robot_spheres``) and contact steps ``contact (N, T)``: ((free, free_radius, free_valid,
    free_depth), dropped). The last state and those next to a contact step may be MAX_PENETRATION
    deep, the others FREE_SLACK; spheres that cannot reach any box of the grid that deep are left
    out, and of the rest each state keeps the ``members`` nearest the boxes' region (leaving one
    out only loosens the fit; ``dropped`` counts the states that lost some)."""
    n, states = spheres.shape[:2]
    contact = np.asarray(contact, bool)
    near_contact = np.zeros((n, states), bool)
    near_contact[:, :-1] |= contact
    near_contact[:, 1:] |= contact
    near_contact[:, -1] = True  # its own step is not in the data
    depth = np.where(near_contact, MAX_PENETRATION, FREE_SLACK).astype(np.float32)
    r = np.broadcast_to(radii, spheres.shape[:-1])
    keep = _region_gap(spheres, r, grid, half) < depth[..., None]
    c, rad, valid, dropped = _compact(spheres, r, keep, members)
    return (c, rad, valid, depth), dropped


def point_evidence(points: np.ndarray, points_valid: np.ndarray, free: tuple[np.ndarray, ...]) -> Evidence:
    """Evidence of contact points ``points (N, T, P, 3)`` (``box_contact_points``): each valid point
    within POINT_REACH of the box's surface; with the ``free`` constraints of ``free_groups``."""
    n = points.shape[0]
    touch = points.reshape(n, -1, 1, 3).astype(np.float32)
    valid = np.asarray(points_valid, bool).reshape(n, -1, 1)
    tol = np.full(valid.shape[:2], POINT_REACH, np.float32)
    return Evidence(touch, np.zeros(valid.shape, np.float32), valid, tol, tol, *free)


def surface_evidence(spheres: np.ndarray, radii: np.ndarray, contact: np.ndarray, free: tuple[np.ndarray, ...],
                     grid: FitGrid, half: float, spacing: float, members: int = 48) -> tuple[Evidence, int]:
    """Evidence that knows only when the robot touched the box, not where: at each contact step t
    some sphere of the end state t+1 (``spheres (N, T+1, K, 3)``) is within POINT_REACH +
    spacing / 2 of the box (``robot_spheres``' sampling error) and at most MAX_PENETRATION in.
    Each step keeps its ``members`` spheres nearest the boxes' region (``dropped``: the steps
    that had more within reach, where the fit may be too tight)."""
    reach = POINT_REACH + spacing / 2
    end = spheres[:, 1:]
    r = np.broadcast_to(radii, end.shape[:-1])
    keep = (_region_gap(end, r, grid, half) < reach) & np.asarray(contact, bool)[..., None]
    c, rad, valid, dropped = _compact(end, r, keep, members)
    shape = valid.shape[:2]
    return Evidence(c, rad, valid, np.full(shape, reach, np.float32), np.full(shape, MAX_PENETRATION, np.float32),
                    *free), dropped


def pack(ev: Evidence, power_of_two: bool = False) -> Evidence:
    """The same constraints with the groups that hold a valid member first and the empty ones cut
    (to the batch's largest count, at least one), so the fit's work follows the contacts;
    ``power_of_two`` rounds the counts up (padding with empty groups), so that batches of
    similar size share one compiled fit."""

    def cut(arrays, valid):
        used = valid.any(axis=-1)  # (E, M)
        count = max(int(used.sum(axis=1).max()), 1)
        if power_of_two:
            count = 1 << (count - 1).bit_length()
        order = np.argsort(~used, axis=1, kind="stable")[:, :count]
        kept = [np.take_along_axis(a, order.reshape(order.shape + (1,) * (a.ndim - 2)), axis=1) for a in arrays]
        extra = count - order.shape[1]  # only when rounding up past the groups there are
        if extra:
            kept = [np.concatenate([a, np.zeros((a.shape[0], extra) + a.shape[2:], a.dtype)], axis=1) for a in kept]
        return kept

    ev = Evidence(*(np.asarray(a) for a in ev))
    touch = cut([ev.touch, ev.touch_radius, ev.touch_valid, ev.touch_reach, ev.touch_depth], ev.touch_valid)
    free = cut([ev.free, ev.free_radius, ev.free_valid, ev.free_depth], ev.free_valid)
    return Evidence(*touch, *free)


__all__ = ["FACES", "SIDE_FACES", "FACE_TOL", "CONTACT_SEARCH", "touched_faces", "episode_faces", "edges_touched",
           "box_contact_points", "robot_spheres", "FitGrid", "Evidence", "BoxFit", "fit_box",
           "POINT_REACH", "MAX_PENETRATION", "FREE_SLACK", "free_groups", "point_evidence", "surface_evidence", "pack"]
