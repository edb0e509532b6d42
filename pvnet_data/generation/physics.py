"""Physically placed scenes: objects dropped by rigid-body physics into a room,
or stood upright on its floor, and the world-from-object poses they come to rest in.

**Why pybullet.** It has a wheel for CPython 3.11 on PyPI (no compiler, no
Blender), it runs headless (``DIRECT``: no GUI, no OpenGL), and in ``DIRECT``
mode the same sequence of calls gives bit-identical results, which is what makes
a scene a function of its seed. It builds convex hulls itself and ships V-HACD
for convex decomposition. It is an optional dependency (the ``scenes`` extra),
imported only inside :func:`settle`; ``mode="upright"`` needs no physics and so
no pybullet (its ``"stable"`` faces need networkx, for trimesh's stable poses,
which the extra also installs).

**Collision shapes.** Each object collides as the *convex hull* of its mesh, as
BlenderProc's rigid bodies do by default (``CONVEX_HULL``): cheap, robust and
exact for convex objects. A concave object therefore rests on its hull: nothing
falls into a mug or through a handle, and a concave face down floats over the
floor by at most its concavity, never sinks below it. (V-HACD would fix that,
but takes seconds per mesh, goes through files on disk and gives compounds of
many hulls; it is not offered here.) The room is static: an infinite plane at z = 0
and four walls (boxes) whose inner faces bound the square of side
``room.size_m`` centred on the origin; the walls are taller than the pile of
spawned objects so that nothing can leave, whatever height the rendered walls have.

**Frames.** Each body's frame in pybullet is the hull's centre of mass with its
principal axes of inertia (uniform density), so the simulation gets the right
mass properties; :attr:`CollisionShape.T_obj_from_body` takes it back to the
mesh's own frame. Poses out are ``T_world_from_obj`` (4x4, metres), world z up,
the floor at z = 0.

**Degenerate meshes.** A mesh that is flat (thinner than ``min_thickness_m``,
1 mm by default, along its thinnest principal axis), has fewer than four
vertices or a hull without volume raises :class:`~pvnet_data.errors.ModelError`
naming the object. There is no silent fallback: a sheet with no volume has no
mass properties, and guessing a thickness would change what is rendered.

**At rest** is a test of motion over a window (:class:`PhysicsSettings`):
a drop still moving after ``max_steps`` returns ``at_rest=False``, and the
caller may draw another placement (the scenes part does, from the scene's
seed).

**Scenes that cannot be made** raise :class:`~pvnet_data.errors.SpecError` with
no file (the caller knows the spec file and may re-raise with it) and the
:class:`Room`'s field at fault: objects whose footprints add up to far more
than the floor, or an object larger than the room. Upright placement that
finds no free place for an object this time raises :class:`PlacementFailed`
(a SpecError): another draw may find one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Sequence

import numpy as np
import trimesh
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from pvnet_data.errors import MissingDependencyError, ModelError, SpecError
from pvnet_data.generation.bullet import INSTALL_HINT, hull_shape, load_pybullet, quiet_stdout

__all__ = ["Room", "PhysicsSettings", "PHYSICS_VERSION", "CollisionShape", "SettledScene", "PlacementFailed",
           "collision_shape", "settle", "INSTALL_HINT"]


class PlacementFailed(SpecError):
    """Upright placement found no free place for an object this time: another
    draw (another generator) may; objects that cannot fit at all raise a plain
    :class:`~pvnet_data.errors.SpecError`."""


#: Drop mode gives up before simulating when the objects' mean footprints add up
#: to more than this many floors: a pile three objects deep everywhere is not a scene.
MAX_COVER = 3.0
#: Drop mode: vertical clearance between the bounding spheres of spawned objects.
SPAWN_GAP_M = 0.005


@dataclass(frozen=True)
class Room:
    """A square room: floor at z = 0, walls at x, y = +-size_m / 2; objects are
    spawned (drop mode) or placed (upright mode) with their centres, or
    footprints, inside the central square of side ``spawn_size_m``, as
    BlenderProc's BOP scripts spawn in the middle of a 2 m room. Errors about
    them name ``size_field``, ``spawn_field``: the settings they came from."""

    size_m: float = 2.0
    spawn_size_m: float = 0.5
    size_field: str = "room.size_m"
    spawn_field: str = "room.spawn_size_m"

    def __post_init__(self):
        if not (np.isfinite(self.size_m) and self.size_m > 0):
            raise SpecError(None, self.size_field, f"expected a positive number of metres, got {self.size_m}")
        if not (0 < self.spawn_size_m <= self.size_m):
            raise SpecError(None, self.spawn_field, f"expected a number in (0, {self.size_field} = {self.size_m}], "
                                                    f"got {self.spawn_size_m}")


@dataclass(frozen=True)
class PhysicsSettings:
    """How the drop is simulated and when it counts as at rest.

    **At rest**: every object stays within ``rest_tol_m`` of its pose at the
    start of a window of ``rest_window_steps`` steps (any point of it: its
    centre's move plus its turn times its bounding radius), looked at every
    ``rest_check_steps`` steps. Not velocities at one step: Bullet keeps a
    resting hull of many small faces (a scanned or bumpy object) in a limit
    cycle of 0.03 mm with spikes of 0.056 rad/s, which a threshold at one step
    never let pass (issue 28). A roll or spin that goes on leaves the tolerance.
    Rolling and spinning friction (metres: the lever arm of the torque that
    resists them) and damping (the share of velocity lost a second) stand in
    for the air and a real floor's softness, without which a sphere on a plane
    rolls for ever."""

    time_step_s: float = 1.0 / 240.0
    max_steps: int = 4800  # 20 simulated seconds
    rest_window_steps: int = 72  # 0.3 s
    rest_check_steps: int = 4  # the window's poses compared every 4 steps (60 Hz)
    rest_tol_m: float = 5e-4
    friction: float = 0.8
    rolling_friction: float = 0.002
    spinning_friction: float = 0.002
    linear_damping: float = 0.1
    angular_damping: float = 0.1
    density_kg_m3: float = 1000.0
    # Bullet keeps convex shapes this far apart (1 mm by default: 1 mm above the floor); 0.1 mm is robust here.
    collision_margin_m: float = 1e-4

    def __post_init__(self):
        if min(self.max_steps, self.rest_window_steps, self.rest_check_steps) < 1 or not (
                self.time_step_s > 0 and self.rest_tol_m > 0):
            raise ValueError(f"physics: expected time_step_s, rest_tol_m and the step counts > 0, got {self}")


#: The simulation's version (:class:`PhysicsSettings`): in the spec hash of specs with scenes.
#: 1: at rest when velocities stayed below thresholds for 30 steps; 2: the rest test over a window.
PHYSICS_VERSION = 2


@dataclass(frozen=True, eq=False)
class CollisionShape:
    """One object's collision geometry: the convex hull of its mesh.

    ``hull`` is in the object (mesh) frame; ``T_obj_from_body`` places the
    body frame (centre of mass, principal axes) in it; ``vertices_body`` (V, 3)
    are ``hull.vertices`` in the body frame (``hull.faces`` index them), as pybullet gets them;
    ``inertia_body`` (3,) the principal moments per unit density."""

    name: str
    hull: trimesh.Trimesh
    T_obj_from_body: np.ndarray
    vertices_body: np.ndarray
    inertia_body: np.ndarray
    radius_m: float = field(init=False)  # bounding sphere about the centre of mass

    def __post_init__(self):
        object.__setattr__(self, "radius_m", float(np.linalg.norm(self.vertices_body, axis=1).max()))

    @property
    def volume_m3(self) -> float:
        return float(self.hull.volume)

    @property
    def mean_footprint_m2(self) -> float:
        """The hull's shadow on the floor averaged over all orientations
        (Cauchy: a quarter of a convex body's surface area)."""
        return float(self.hull.area) / 4.0

    @cached_property
    def R_rest_from_obj(self) -> np.ndarray:
        """(3, 3) the hull's most probable resting orientation on a plane
        (trimesh's quasi-static stable poses), z up. Cached: it takes about a
        second for a hull of a few thousand vertices."""
        try:
            import networkx  # noqa: F401  trimesh's stable poses walk a graph with it
        except ImportError:
            raise MissingDependencyError(f"upright_from='stable' needs networkx: {INSTALL_HINT}") from None
        transforms, _ = self.hull.compute_stable_poses(center_mass=self.T_obj_from_body[:3, 3], seed=0)
        if len(transforms) == 0:
            raise ModelError(self.name, "no stable resting pose found on its convex hull")
        return np.array(transforms[0][:3, :3])


@dataclass(frozen=True)
class SettledScene:
    """What :func:`settle` gives: ``T_world_from_obj`` (N, 4, 4) in the order of
    the shapes; ``steps`` simulated (0 in upright mode); ``at_rest`` False when
    the drop hit ``max_steps`` first (the poses are those of the last step)."""

    T_world_from_obj: np.ndarray
    steps: int
    at_rest: bool


def collision_shape(mesh: trimesh.Trimesh, name: str = "object", min_thickness_m: float = 1e-3) -> CollisionShape:
    """The collision shape of ``mesh`` (metres): its convex hull, with the body
    frame at the hull's centre of mass and along its principal axes.

    Raises ModelError naming ``name`` for a mesh physics cannot use (see the
    module docstring)."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if len(vertices) < 4 or not np.isfinite(vertices).all():
        raise ModelError(name, f"cannot be simulated: {len(vertices)} vertices, need at least 4 finite ones")
    centred = vertices - vertices.mean(axis=0)
    axes = np.linalg.svd(centred, full_matrices=False)[2]  # rows: principal directions, thinnest last
    thickness = float(np.ptp(centred @ axes[-1]))
    if thickness < min_thickness_m:
        raise ModelError(name, f"is flat ({thickness * 1e3:.3g} mm thick, less than {min_thickness_m * 1e3:.3g} mm):"
                               " physics needs a volume; give the mesh a thickness")
    try:
        hull = trimesh.Trimesh(vertices, process=False).convex_hull
    except Exception as e:  # qhull's errors for degenerate input have no common base class
        raise ModelError(name, f"has no convex hull to collide with: {e}") from None
    if not (hull.is_volume and hull.volume > 0):
        raise ModelError(name, "its convex hull has no volume: physics cannot use it")
    com = np.array(hull.center_mass, dtype=np.float64)
    # trimesh's principal axes are eigh's of the inertia tensor, as rows, ascending moments
    moments, vectors = np.array(hull.principal_inertia_components), np.array(hull.principal_inertia_vectors).T
    if np.linalg.det(vectors) < 0:  # a right-handed body frame
        vectors[:, 2] = -vectors[:, 2]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = vectors, com
    # moment_inertia is for trimesh's density 1: per unit density, as wanted.
    return CollisionShape(name=name, hull=hull, T_obj_from_body=T,
                          vertices_body=(np.array(hull.vertices) - com) @ vectors,
                          inertia_body=np.maximum(moments, 0.0))


def settle(shapes: Sequence[trimesh.Trimesh | CollisionShape], room: Room = Room(),
           rng: np.random.Generator | int = 0, mode: str = "drop", *, min_gap_m: float = 0.01,
           upright_from: str = "stable", physics: PhysicsSettings = PhysicsSettings()) -> SettledScene:
    """Place one instance per entry of ``shapes`` (meshes in metres, or their
    :func:`collision_shape`) in ``room`` and return where each comes to rest.

    ``mode="drop"``: random rotations, x, y uniform in the spawn square, heights
    stacked so that no two bounding spheres overlap; then pybullet simulates
    at a fixed time step until every object is at rest (``physics``).
    ``mode="upright"``: each object stands on its floor face (``upright_from``:
    ``"stable"``, its hull's most probable stable pose, or ``"model"``, the mesh's
    own z up), with a random yaw and x, y, its footprint inside the spawn
    square and at least ``min_gap_m`` from every other footprint; rejection
    sampling, no physics.

    The same inputs and ``rng`` (a seed or a Generator in the same state) give
    bit-identical poses.
    """
    if mode not in ("drop", "upright"):
        raise ValueError(f"mode: expected 'drop' or 'upright', got {mode!r}")
    if upright_from not in ("stable", "model"):
        raise ValueError(f"upright_from: expected 'stable' or 'model', got {upright_from!r}")
    rng = np.random.default_rng(rng)
    cache: dict[int, CollisionShape] = {}  # instances of one mesh share a shape
    prepared = []
    for i, s in enumerate(shapes):
        if not isinstance(s, CollisionShape):
            if id(s) not in cache:  # errors name it by its place; collision_shape(mesh, name) names it
                cache[id(s)] = collision_shape(s, f"shapes[{i}]")
            s = cache[id(s)]
        prepared.append(s)
    if not prepared:
        return SettledScene(np.zeros((0, 4, 4)), 0, True)
    for s in prepared:
        if 2.0 * s.radius_m > room.size_m:
            raise SpecError(None, room.size_field, f"{s.name} ({2e3 * s.radius_m:.0f} mm across) does not fit in a "
                                                 f"room of {room.size_m} m")
    if mode == "drop":
        return _drop(prepared, room, rng, physics)
    return _upright(prepared, room, rng, min_gap_m, upright_from)


# --- drop ---------------------------------------------------------------------------

def _spawn(shapes: list[CollisionShape], room: Room, rng: np.random.Generator):
    """Start poses (body frames): uniform rotations, x, y uniform in the spawn
    square (the bounding sphere inside it where it fits), each object as low as
    it goes without its bounding sphere meeting the floor or an earlier one."""
    n = len(shapes)
    quats = Rotation.random(n, rng=rng).as_quat()  # (n, 4) x, y, z, w: pybullet's order
    unit_xy = rng.uniform(-1.0, 1.0, (n, 2))
    radii = np.array([s.radius_m for s in shapes])
    centres = np.zeros((n, 3))
    for i in range(n):
        reach = max(room.spawn_size_m / 2.0 - radii[i], 0.0)
        centres[i, :2] = unit_xy[i] * reach
        z = radii[i] + SPAWN_GAP_M
        for j in range(i):
            d2 = float(np.sum((centres[i, :2] - centres[j, :2]) ** 2))
            reach_ij = radii[i] + radii[j] + SPAWN_GAP_M
            if d2 < reach_ij ** 2:
                z = max(z, centres[j, 2] + np.sqrt(reach_ij ** 2 - d2))
        centres[i, 2] = z
    return quats, centres


def _drop(shapes: list[CollisionShape], room: Room, rng: np.random.Generator,
          physics: PhysicsSettings) -> SettledScene:
    cover = sum(s.mean_footprint_m2 for s in shapes) / room.size_m ** 2
    if cover > MAX_COVER:
        raise SpecError(None, room.size_field, f"{len(shapes)} objects cover {cover:.1f} floors of a {room.size_m} m "
                                             f"room on average (at most {MAX_COVER:g}): fewer objects or a larger room")
    quats, centres = _spawn(shapes, room, rng)  # every random draw before the simulation
    p = load_pybullet()
    with quiet_stdout():
        cid = p.connect(p.DIRECT)  # a server of its own: nothing left from an earlier scene
    if cid < 0:
        raise RuntimeError("pybullet could not start a DIRECT physics server")
    try:
        bodies = _build_world(p, cid, shapes, room, quats, centres, physics)
        steps, at_rest = _simulate(p, cid, bodies, physics, np.array([s.radius_m for s in shapes]))
        poses = np.zeros((len(shapes), 4, 4))
        for k, (body, s) in enumerate(zip(bodies, shapes)):
            position, quat = p.getBasePositionAndOrientation(body, physicsClientId=cid)
            T_world_from_body = np.eye(4)
            T_world_from_body[:3, :3] = Rotation.from_quat(quat).as_matrix()
            T_world_from_body[:3, 3] = position
            poses[k] = T_world_from_body @ np.linalg.inv(s.T_obj_from_body)
    finally:
        p.disconnect(physicsClientId=cid)  # a long loop of scenes must not leak servers
    return SettledScene(poses, steps, at_rest)


def _build_world(p, cid, shapes, room, quats, centres, physics) -> list[int]:
    p.resetSimulation(physicsClientId=cid)
    p.setGravity(0.0, 0.0, -9.81, physicsClientId=cid)
    # deterministicOverlappingPairs: broadphase pairs in a fixed order, not by address.
    p.setPhysicsEngineParameter(fixedTimeStep=physics.time_step_s, numSubSteps=0, deterministicOverlappingPairs=1,
                                physicsClientId=cid)
    statics = [p.createMultiBody(0.0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid), physicsClientId=cid)]
    half, thick = room.size_m / 2.0, 0.5
    height = max(2.0, 2.0 * float((centres[:, 2] + [s.radius_m for s in shapes]).max()))
    for axis in (0, 1):
        extents = [half + 2 * thick, half + 2 * thick, height / 2.0]
        extents[axis] = thick
        wall = p.createCollisionShape(p.GEOM_BOX, halfExtents=extents, physicsClientId=cid)
        for sign in (-1.0, 1.0):
            position = [0.0, 0.0, height / 2.0]
            position[axis] = sign * (half + thick)
            statics.append(p.createMultiBody(0.0, wall, basePosition=position, physicsClientId=cid))
    for body in statics:
        p.changeDynamics(body, -1, lateralFriction=physics.friction, physicsClientId=cid)
    made: dict[int, int] = {}
    bodies = []
    for s, q, c in zip(shapes, quats, centres):
        if id(s) not in made:  # one collision shape per distinct object
            made[id(s)] = hull_shape(p, cid, s.vertices_body, np.asarray(s.hull.faces))
        mass = physics.density_kg_m3 * s.volume_m3
        body = p.createMultiBody(mass, made[id(s)], basePosition=c.tolist(), baseOrientation=q.tolist(),
                                 useMaximalCoordinates=True, physicsClientId=cid)
        # mass again with the inertia: for a maximal-coordinates body, pybullet
        # 3.2.7 sets the mass to 0 when only localInertiaDiagonal is given.
        p.changeDynamics(body, -1, mass=mass, localInertiaDiagonal=(physics.density_kg_m3 * s.inertia_body).tolist(),
                         lateralFriction=physics.friction, rollingFriction=physics.rolling_friction,
                         spinningFriction=physics.spinning_friction, linearDamping=physics.linear_damping,
                         angularDamping=physics.angular_damping, collisionMargin=physics.collision_margin_m,
                         physicsClientId=cid)
        bodies.append(body)
    return bodies


def _simulate(p, cid, bodies: list[int], physics: PhysicsSettings, radii: np.ndarray) -> tuple[int, bool]:
    """Step until every body has stayed within ``physics.rest_tol_m`` of its
    pose at the start of a window of ``rest_window_steps`` steps
    (:class:`PhysicsSettings`), or ``max_steps``. A body at the top of a
    bounce, or rolling, leaves the tolerance within the window; one that moves
    by a NaN (a blown-up simulation) is never at rest."""
    every, window, tol = physics.rest_check_steps, physics.rest_window_steps, physics.rest_tol_m
    anchor_c = anchor_q = None
    quiet = 0
    for step in range(1, physics.max_steps + 1):
        p.stepSimulation(physicsClientId=cid)
        if step % every and step != physics.max_steps:
            continue
        states = [p.getBasePositionAndOrientation(b, physicsClientId=cid) for b in bodies]
        c = np.array([s[0] for s in states])
        q = np.array([s[1] for s in states])
        if anchor_c is None:
            anchor_c, anchor_q, quiet = c, q, 0
            continue
        cos_half = np.minimum(np.abs(np.einsum("bi,bi->b", q, anchor_q)), 1.0)
        moved = np.linalg.norm(c - anchor_c, axis=1) + radii * 2.0 * np.arccos(cos_half)
        if not (moved <= tol).all():  # a NaN is never at rest
            anchor_c, anchor_q, quiet = c, q, 0
            continue
        quiet += every
        if quiet >= window:
            return step, True
    return physics.max_steps, False


# --- upright ------------------------------------------------------------------------

#: Upright mode: tries per object, each a fresh yaw and x, y, before giving up.
UPRIGHT_TRIES = 200


def _footprint(vertices_xy: np.ndarray) -> np.ndarray:
    """The convex footprint (K, 2) of points, counter-clockwise."""
    return vertices_xy[ConvexHull(vertices_xy).vertices]


def _separation(a: np.ndarray, b: np.ndarray) -> float:
    """A lower bound of the distance between convex polygons ``a`` and ``b``
    (counter-clockwise): the widest gap along one of their edge normals
    (separating axes). Negative when they overlap."""
    best = -np.inf
    for poly, other in ((a, b), (b, a)):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)  # outward for counter-clockwise
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        gaps = np.einsum("ekd,ed->ek", other[None, :, :] - poly[:, None, :], normals).min(axis=1)
        best = max(best, float(gaps.max()))
    return best


def _upright(shapes: list[CollisionShape], room: Room, rng: np.random.Generator, min_gap_m: float,
             upright_from: str) -> SettledScene:
    rests = [s.R_rest_from_obj if upright_from == "stable" else np.eye(3) for s in shapes]
    area = room.spawn_size_m ** 2
    total = sum(ConvexHull((np.asarray(s.hull.vertices) @ R.T)[:, :2]).volume for s, R in zip(shapes, rests))
    if total > area:
        raise SpecError(None, room.spawn_field, f"{len(shapes)} upright footprints cover {total:.3g} m^2, more "
                                                  f"than the spawn square of {room.spawn_size_m} m ({area:.3g} m^2)")
    lo, hi = -room.spawn_size_m / 2.0, room.spawn_size_m / 2.0
    placed: list[np.ndarray] = []
    poses = np.zeros((len(shapes), 4, 4))
    for k, (s, R_rest) in enumerate(zip(shapes, rests)):
        for _ in range(UPRIGHT_TRIES):
            yaw, u = rng.uniform(0.0, 2.0 * np.pi), rng.uniform(0.0, 1.0, 2)
            R = Rotation.from_rotvec([0.0, 0.0, yaw]).as_matrix() @ R_rest
            vertices = np.asarray(s.hull.vertices) @ R.T
            foot = _footprint(vertices[:, :2])
            low, high = lo - foot.min(axis=0), hi - foot.max(axis=0)  # the shifts that keep it in the square
            if (low > high).any():
                continue
            shift = low + u * (high - low)
            moved = foot + shift
            if all(_separation(moved, other) >= min_gap_m for other in placed):
                break
        else:
            raise PlacementFailed(None, room.spawn_field,
                                  f"no free place for object {k} ({s.name}) after {UPRIGHT_TRIES} tries with "
                                  f"min_gap_m = {min_gap_m} in a spawn square of {room.spawn_size_m} m: fewer "
                                  "objects or a larger square")
        placed.append(moved)
        poses[k] = np.eye(4)
        poses[k, :3, :3] = R
        poses[k, :3, 3] = [shift[0], shift[1], -vertices[:, 2].min()]  # the lowest vertex on the floor
    return SettledScene(poses, 0, True)
