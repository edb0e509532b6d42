"""Physically placed scenes (pvnet_data.generation.physics): objects dropped
into a room come to rest on the floor or on each other, never below it, never
inside each other, never floating and never outside the walls; upright objects
stand on a stable face, apart; the same seed gives the same bits in any process.

Every check is made here without pybullet, from the returned poses and the
meshes alone: the floor is z = 0, and depth inside a convex hull is the
smallest distance to its faces' planes."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from pvnet_data.assets.synthetic import demo_mesh
from pvnet_data.errors import MissingDependencyError, ModelError, SpecError
from pvnet_data.generation.physics import PhysicsSettings, PlacementFailed, Room, collision_shape, settle

TESTS = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def pybullet():
    return pytest.importorskip("pybullet", reason="rigid-body drops need pybullet (the scenes extra)")


def scene_meshes() -> list[trimesh.Trimesh]:
    """Small meshes of every kind: flat-faced, round, concave (torus), an
    asymmetric one (the demo duck, coarse) and a box whose origin is far from
    its centre of mass (so that a pose given in the body frame, not the
    mesh's, is caught)."""
    v, f, _ = demo_mesh(24, 36)
    offset = trimesh.creation.box((0.08, 0.05, 0.03))
    offset.apply_translation([0.06, -0.04, 0.05])
    return [trimesh.creation.box((0.1, 0.06, 0.04)), trimesh.creation.cylinder(0.03, 0.12, sections=24),
            trimesh.creation.icosphere(2, 0.04), trimesh.creation.capsule(0.08, 0.025, count=[12, 12]),
            trimesh.creation.torus(0.05, 0.015, major_sections=24, minor_sections=12),
            trimesh.Trimesh(v, f, process=False), offset]


def drop_scene(n: int, seed: int, room: Room = Room()):
    meshes = scene_meshes()
    return settle([meshes[i % len(meshes)] for i in range(n)], room, seed, mode="drop")


def digest(poses: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(poses, dtype=np.float64).tobytes()).hexdigest()


def posed_hulls(meshes, poses) -> list[trimesh.Trimesh]:
    return [m.convex_hull.copy().apply_transform(T) for m, T in zip(meshes, poses)]


def probe_points(hull: trimesh.Trimesh, seed: int) -> np.ndarray:
    """Points on a hull's surface: its vertices, points along its edges every
    millimetre (edge-on-edge contacts) and random points on its faces."""
    ends = hull.vertices[hull.edges_unique]
    steps = np.ceil(np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1) / 1e-3).astype(int)
    t = np.concatenate([np.arange(1, n) / n for n in steps])[:, None]
    which = np.repeat(np.arange(len(ends)), steps - 1)
    along = ends[which, 0] * (1 - t) + ends[which, 1] * t
    faces, _ = trimesh.sample.sample_surface(hull, 1000, seed=seed)
    return np.concatenate([hull.vertices, along, faces])


def near(a: trimesh.Trimesh, b: trimesh.Trimesh, gap: float) -> bool:
    """Whether the bounding boxes of two meshes come within ``gap``."""
    return bool((a.bounds[0] <= b.bounds[1] + gap).all() and (b.bounds[0] <= a.bounds[1] + gap).all())


def depth_inside(hull: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """How deep each point lies inside a convex hull (negative: outside):
    the smallest distance to the planes of its faces."""
    n = hull.face_normals
    offsets = np.einsum("fd,fd->f", n, hull.triangles[:, 0])
    return (offsets[None, :] - points @ n.T).min(axis=1)


def polygon_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Distance between two convex polygons (counter-clockwise vertices), 0
    if they overlap: for disjoint ones, the least vertex-to-edge distance."""
    def inside(poly, pts):
        e = np.roll(poly, -1, 0) - poly
        rel = pts[:, None, :] - poly[None, :, :]
        cross = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]
        return (cross >= 0).all(axis=1)

    if inside(a, b).any() or inside(b, a).any():
        return 0.0
    best = np.inf
    for poly, pts in ((a, b), (b, a)):
        p0, p1 = poly, np.roll(poly, -1, 0)
        d = p1 - p0
        t = np.clip(np.einsum("kpd,pd->kp", pts[:, None] - p0[None], d) / np.einsum("pd,pd->p", d, d), 0, 1)
        closest = p0[None] + t[..., None] * d[None]
        best = min(best, float(np.linalg.norm(pts[:, None] - closest, axis=2).min()))
    return best


# --- drop ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def pile(pybullet):
    """14 objects in a small room, so that they lie on and against each other
    (8 of them off the floor)."""
    room = Room(size_m=0.3, spawn_size_m=0.27)
    meshes = scene_meshes()
    meshes = [meshes[i % len(meshes)] for i in range(14)]
    scene = settle(meshes, room, 4, mode="drop")
    hulls = posed_hulls(meshes, scene.T_world_from_obj)
    return room, scene, hulls, [probe_points(h, k) for k, h in enumerate(hulls)]


@pytest.mark.physics
def test_a_dropped_pile_comes_to_rest_in_time(pile):
    _, scene, _, _ = pile
    assert scene.at_rest and 0 < scene.steps < PhysicsSettings().max_steps
    assert scene.T_world_from_obj.shape == (14, 4, 4)
    R = scene.T_world_from_obj[:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-9) and np.allclose(np.linalg.det(R), 1.0)


@pytest.mark.physics
def test_nothing_sinks_floats_or_leaves_the_room(pile):
    room, scene, hulls, points = pile
    lowest = np.array([h.vertices[:, 2].min() for h in hulls])
    assert lowest.min() >= -1e-3, f"sinks into the floor by {-lowest.min() * 1e3:.2f} mm"
    half = room.size_m / 2.0
    for k, h in enumerate(hulls):
        assert (np.abs(h.vertices[:, :2]) <= half + 1e-3).all(), f"object {k} is outside the walls"
    pytest.importorskip("rtree", reason="trimesh.proximity needs rtree (the test extra)")
    on_floor = lowest < 2e-3
    assert on_floor.sum() <= len(hulls) // 2, "a pile: many objects must lie on others"
    for k in np.flatnonzero(~on_floor):
        gap = np.inf
        for j in range(len(hulls)):
            if j != k and near(hulls[k], hulls[j], 2e-3):
                # The plane distance never exceeds the true one: points it puts
                # 2 mm away or more are, so only the rest need the exact distance.
                candidates = points[k][depth_inside(hulls[j], points[k]) > -2e-3]
                if len(candidates):
                    gap = min(gap, trimesh.proximity.closest_point(hulls[j], candidates)[1].min())
        assert gap < 2e-3, f"object {k} floats: {gap * 1e3:.1f} mm from the nearest object"


@pytest.mark.physics
def test_no_two_objects_interpenetrate(pile):
    _, _, hulls, points = pile
    touching = 0
    for a in range(len(hulls)):
        for b in range(len(hulls)):
            if a != b and near(hulls[a], hulls[b], 2e-3):
                deepest = depth_inside(hulls[b], points[a]).max()
                assert deepest <= 1e-3, f"object {a} is {deepest * 1e3:.2f} mm inside object {b}"
                touching += deepest > -2e-3
    assert touching > 0, "objects that touch none of the others test nothing here"


def test_the_depth_and_distance_checks_see_what_they_must():
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    assert np.allclose(depth_inside(box, np.array([[0, 0, 0.048], [0, 0, 0.051], [0, 0, 0]])), [0.002, -0.001, 0.05])
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert polygon_distance(square, square + [1.5, 2.0]) == pytest.approx(np.hypot(0.5, 1.0))
    assert polygon_distance(square, square + [0.5, 0.5]) == 0.0
    assert polygon_distance(square, square * 0.2 + 0.4) == 0.0  # one inside the other


@pytest.mark.physics
def test_the_same_seed_gives_the_same_bits_in_any_process(pybullet):
    first = drop_scene(6, seed=11)
    again = drop_scene(6, seed=11)
    assert np.array_equal(first.T_world_from_obj, again.T_world_from_obj) and first.steps == again.steps
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from test_physics import drop_scene, digest; "
            "print(digest(drop_scene(6, seed=11).T_world_from_obj))")
    r = subprocess.run([sys.executable, "-c", code, str(TESTS)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == digest(first.T_world_from_obj)
    other = drop_scene(6, seed=12)
    assert not np.allclose(other.T_world_from_obj, first.T_world_from_obj, atol=1e-3)
    # A Generator is taken as is: the same state, the same scene.
    assert np.array_equal(drop_scene(6, np.random.default_rng(11)).T_world_from_obj, first.T_world_from_obj)


def bumpy_meshes() -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """Issue 28's reproducer: a nearly round convex object with bumps (a
    sphere's vertices moved radially by 3 %), as scanned objects are, and a
    copy squashed by (1, 0.75, 0.6)."""
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.045)
    v = m.vertices * (1 + np.random.default_rng(0).normal(0, 0.03, len(m.vertices)))[:, None]
    return trimesh.Trimesh(v, m.faces, process=False), trimesh.Trimesh(v * [1, 0.75, 0.6], m.faces, process=False)


def issue_scene_rng() -> np.random.Generator:
    """The generator that dropped scene 88 of the issue's run (seed 3), at the
    state the scenes part hands to settle (after the instance counts of the two
    objects, 2 and 1, and the primitives' count, 0)."""
    rng = np.random.default_rng(np.random.SeedSequence(3, spawn_key=(6, 88)))
    assert [int(rng.integers(1, 3)), int(rng.integers(1, 3)), int(rng.integers(0, 1))] == [2, 1, 0]
    return rng


@pytest.mark.physics
def test_a_bumpy_hull_rocking_in_place_is_at_rest(pybullet, monkeypatch):
    """Issue 28: this scene was 'still moving after 4800 physics steps' and
    ended the run. Its first object lies on the floor in a limit cycle of
    Bullet's contacts: speeds up to 0.056 rad/s every 0.6 s, above the old
    test's 0.05 rad/s at every step, for ever, while it moves by hundredths of a
    millimetre. The rest test over a window takes it as at rest, soon."""
    from pvnet_data.generation import physics

    a, b = bumpy_meshes()
    seen = {}
    simulate = physics._simulate

    def then_watch(p, cid, bodies, settings, radii):
        """After the rest test: two more simulated seconds, the fastest turn
        and the farthest move of any point of any object seen in them."""
        steps, at_rest = simulate(p, cid, bodies, settings, radii)
        start = [p.getBasePositionAndOrientation(body, physicsClientId=cid) for body in bodies]
        peak = moved = 0.0
        for _ in range(480):
            p.stepSimulation(physicsClientId=cid)
            for body, (c0, q0), r in zip(bodies, start, radii):
                peak = max(peak, float(np.linalg.norm(p.getBaseVelocity(body, physicsClientId=cid)[1])))
                c, q = p.getBasePositionAndOrientation(body, physicsClientId=cid)
                turn = 2 * np.arccos(min(1.0, abs(float(np.dot(q, q0)))))
                moved = max(moved, float(np.linalg.norm(np.subtract(c, c0))) + r * turn)
        seen.update(peak=peak, moved=moved)
        return steps, at_rest

    monkeypatch.setattr(physics, "_simulate", then_watch)
    scene = settle([a, a, b], Room(2.0, 1.0), issue_scene_rng())
    assert scene.at_rest and scene.steps < 1000, scene.steps
    assert seen["peak"] > 0.05, "the scene no longer rocks: it tests nothing of the old failure"
    assert seen["moved"] < 1e-4, f"moved {seen['moved'] * 1e3:.3f} mm after it counted as at rest"


@pytest.mark.physics
@pytest.mark.slow
def test_bumpy_objects_come_to_rest_in_every_scene(pybullet):
    """Issue 28's reproducer at the physics level: 150 scenes of 1 or 2
    instances of each bumpy object (scene 88 failed among the first 300 before)."""
    a, b = (collision_shape(m, n) for m, n in zip(bumpy_meshes(), "ab"))
    for s in range(40, 190):
        rng = np.random.default_rng(np.random.SeedSequence(3, spawn_key=(6, s)))
        shapes = [a] * int(rng.integers(1, 3)) + [b] * int(rng.integers(1, 3))
        rng.integers(0, 1)
        scene = settle(shapes, Room(2.0, 1.0), rng)
        assert scene.at_rest and scene.steps < 1500, (s, scene.steps)


class ScriptedBodies:
    """Stands in for pybullet in :func:`physics._simulate`: one body whose
    pose at step k is ``pose(k)``."""

    def __init__(self, pose):
        self.pose, self.k = pose, 0

    def stepSimulation(self, physicsClientId):
        self.k += 1

    def getBasePositionAndOrientation(self, body, physicsClientId):
        return self.pose(self.k)


def test_the_rest_test_is_about_motion_over_a_window():
    from pvnet_data.generation.physics import _simulate

    settings = PhysicsSettings(max_steps=2400)
    dt, r = settings.time_step_s, 0.045

    def rolling(speed):  # a ball of radius r rolling along x
        def pose(k):
            x = speed * k * dt
            half = x / r / 2
            return (x, 0.0, r), (0.0, np.sin(half), 0.0, np.cos(half))
        return pose

    jitter = np.random.default_rng(0).normal(0, 2e-5, (2401, 3))
    sim = lambda pose: _simulate(ScriptedBodies(pose), 0, [0], settings, np.array([r]))  # noqa: E731
    assert sim(rolling(0.003)) == (2400, False)  # 3 mm/s for ever: never at rest
    assert sim(rolling(0.0)) == (settings.rest_window_steps + settings.rest_check_steps, True)
    steps, at_rest = sim(lambda k: (tuple(jitter[k]), (0.0, 0.0, 0.0, 1.0)))  # 0.02 mm of noise
    assert at_rest and steps <= settings.rest_window_steps + settings.rest_check_steps
    # Dropped from 0.5 m: it lands at step 77 (0.32 s), and is at rest a window later, not while it falls.
    landed = int(np.ceil(np.sqrt(0.5 / 4.905) / dt))
    steps, at_rest = sim(lambda k: ((0.0, 0.0, max(0.5 - 4.905 * (k * dt) ** 2, 0.0)), (0.0, 0.0, 0.0, 1.0)))
    assert at_rest and landed + settings.rest_window_steps <= steps <= landed + settings.rest_window_steps + 2 * 4
    assert sim(lambda k: ((np.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))) == (2400, False)


@pytest.mark.physics
def test_a_drop_cut_short_says_so(pybullet):
    scene = settle(scene_meshes()[:3], Room(), 0, physics=PhysicsSettings(max_steps=5))
    assert not scene.at_rest and scene.steps == 5


@pytest.mark.physics
def test_no_physics_server_outlives_its_scene(pybullet, monkeypatch):
    from pvnet_data.generation import physics

    def connected():
        return [i for i in range(64) if pybullet.isConnected(physicsClientId=i)]

    before = connected()
    settle(scene_meshes()[:2], Room(), 0)
    assert connected() == before

    def blow_up(*args):
        raise RuntimeError("mid-simulation")

    monkeypatch.setattr(physics, "_simulate", blow_up)
    with pytest.raises(RuntimeError, match="mid-simulation"):
        settle(scene_meshes()[:2], Room(), 0)
    assert connected() == before


# --- upright ------------------------------------------------------------------------

def test_upright_objects_stand_on_a_stable_face_apart():
    pytest.importorskip("networkx", reason="trimesh's stable poses need networkx (the scenes extra)")
    meshes = scene_meshes()
    meshes = [meshes[i % 5] for i in range(10)]  # box, cylinder, sphere, capsule, torus
    room = Room(size_m=2.0, spawn_size_m=0.6)
    scene = settle(meshes, room, 5, mode="upright", min_gap_m=0.01)
    assert scene.steps == 0 and scene.at_rest
    hulls = posed_hulls(meshes, scene.T_world_from_obj)
    feet = []
    for k, (h, m) in enumerate(zip(hulls, meshes)):
        z = h.vertices[:, 2]
        assert abs(z.min()) < 1e-9, f"object {k} does not stand on the floor"
        contact = h.vertices[z < 1e-6, :2]
        assert k % 5 not in (0, 1, 4) or len(contact) >= 3, f"object {k} stands on an edge or a point"
        com = (m.convex_hull.center_mass @ scene.T_world_from_obj[k, :3, :3].T + scene.T_world_from_obj[k, :3, 3])
        if k % 5 in (0, 1, 4):  # flat-bottomed on their most likely face: a face down, the centre of mass over it
            contact_hull = ConvexHull(contact)
            assert contact_hull.volume > 1e-4
            assert (contact_hull.equations[:, :2] @ com[:2] + contact_hull.equations[:, 2] <= 1e-9).all()
        foot = h.vertices[:, :2][ConvexHull(h.vertices[:, :2]).vertices]
        assert (np.abs(foot) <= room.spawn_size_m / 2 + 1e-9).all(), f"object {k} is outside the spawn square"
        feet.append(foot)
    # The box lies on its largest face, as it is most likely to come to rest.
    assert np.ptp(hulls[0].vertices[:, 2]) == pytest.approx(0.04)
    gaps = [polygon_distance(feet[a], feet[b]) for a in range(len(feet)) for b in range(a)]
    assert min(gaps) >= 0.01 - 1e-9
    assert min(gaps) < 0.1, "objects spread so far apart test no gap"
    again = settle(meshes, room, 5, mode="upright", min_gap_m=0.01)
    assert np.array_equal(again.T_world_from_obj, scene.T_world_from_obj)
    assert not np.array_equal(settle(meshes, room, 6, mode="upright").T_world_from_obj, scene.T_world_from_obj)


def test_upright_from_the_model_keeps_its_z_up():
    meshes = scene_meshes()[:2]  # box, cylinder (along z)
    scene = settle(meshes, Room(), 0, mode="upright", upright_from="model")
    for T, m in zip(scene.T_world_from_obj, meshes):
        assert np.allclose(T[:3, 2], [0, 0, 1])  # the model's z is the world's
        assert (m.vertices @ T[:3, :3].T + T[:3, 3])[:, 2].min() == pytest.approx(0.0, abs=1e-12)


def test_upright_needs_no_pybullet(monkeypatch):
    monkeypatch.setitem(sys.modules, "pybullet", None)  # import pybullet now raises ImportError
    settle(scene_meshes()[:2], Room(), 0, mode="upright", upright_from="model")
    with pytest.raises(MissingDependencyError, match=r"pip install 'pvnet-data\[scenes\]'"):
        settle(scene_meshes()[:2], Room(), 0, mode="drop")
    monkeypatch.setitem(sys.modules, "networkx", None)
    with pytest.raises(MissingDependencyError, match=r"'stable' needs networkx: pip install 'pvnet-data\[scenes\]'"):
        settle(scene_meshes()[:2], Room(), 0, mode="upright")


def test_importing_the_module_loads_no_pybullet():
    code = "import sys, pvnet_data, pvnet_data.generation.physics; sys.exit('pybullet' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0


# --- errors -------------------------------------------------------------------------

def test_objects_that_cannot_fit_are_refused_naming_the_setting():
    boxes = [trimesh.creation.box((0.3, 0.3, 0.3))] * 60
    with pytest.raises(SpecError, match=r"room\.size_m: 60 objects cover 8\.1 floors"):
        settle(boxes, Room(size_m=1.0, spawn_size_m=0.5), 0, mode="drop")  # before any simulation
    with pytest.raises(SpecError, match=r"room\.spawn_size_m: 60 upright footprints cover 5\.4 m\^2"):
        settle(boxes, Room(size_m=1.0, spawn_size_m=0.5), 0, mode="upright", upright_from="model")
    # Footprints that add up to less than the square but cannot be placed 1 cm apart in it.
    with pytest.raises(PlacementFailed, match=r"no free place for object \d \(shapes\[0\]\) after 200 tries"):
        settle([trimesh.creation.box((0.2, 0.2, 0.1))] * 4, Room(size_m=1.0, spawn_size_m=0.41), 0,
               mode="upright", upright_from="model")
    with pytest.raises(SpecError, match=r"room\.size_m: shapes\[0\] \(\d+ mm across\) does not fit in a room of 0\.2"):
        settle([trimesh.creation.box((0.3, 0.1, 0.1))], Room(size_m=0.2, spawn_size_m=0.2), 0)
    with pytest.raises(SpecError, match="room.spawn_size_m"):
        Room(size_m=1.0, spawn_size_m=2.0)
    with pytest.raises(ValueError, match="mode: expected 'drop' or 'upright', got 'fall'"):
        settle(boxes, Room(), 0, mode="fall")


def test_the_errors_name_the_settings_the_room_came_from():
    """A room made from a spec's settings names them itself: the caller remaps nothing."""
    spec_room = {"size_field": "scenes.room.size_m", "spawn_field": "scenes.spawn_size_m"}
    boxes = [trimesh.creation.box((0.3, 0.3, 0.3))] * 60
    with pytest.raises(SpecError, match=r"^scenes\.room\.size_m: 60 objects cover 8\.1 floors") as caught:
        settle(boxes, Room(1.0, 0.5, **spec_room), 0, mode="drop")
    assert caught.value.field == "scenes.room.size_m"
    with pytest.raises(SpecError, match=r"^scenes\.spawn_size_m: 60 upright footprints"):
        settle(boxes, Room(1.0, 0.5, **spec_room), 0, mode="upright", upright_from="model")
    with pytest.raises(PlacementFailed) as caught:
        settle([trimesh.creation.box((0.2, 0.2, 0.1))] * 4, Room(1.0, 0.41, **spec_room), 0, mode="upright",
               upright_from="model")
    assert caught.value.field == "scenes.spawn_size_m"
    with pytest.raises(SpecError, match=r"^scenes\.room\.size_m: shapes\[0\] \(\d+ mm across\)"):
        settle([trimesh.creation.box((0.3, 0.1, 0.1))], Room(0.2, 0.2, **spec_room), 0)
    with pytest.raises(SpecError, match=r"^scenes\.spawn_size_m: expected a number in \(0, scenes\.room\.size_m = 1"):
        Room(1.0, 2.0, **spec_room)


def test_a_mesh_physics_cannot_use_is_refused_naming_it():
    flat = trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0]], [[0, 1, 2], [0, 2, 3]])
    with pytest.raises(ModelError, match=r"^sign: is flat \(0 mm thick, less than 1 mm\)"):
        collision_shape(flat, "sign")
    with pytest.raises(ModelError, match=r"^shapes\[1\]: is flat \(0\.5 mm thick"):
        settle([trimesh.creation.box((0.1, 0.1, 0.1)), trimesh.creation.box((0.1, 0.1, 5e-4))], Room(), 0,
               mode="upright")
    with pytest.raises(ModelError, match=r"^shapes\[0\]: is flat \(0\.1 mm thick"):
        settle([trimesh.creation.box((0.1, 0.1, 1e-4))], Room(), 0)  # drop mode too, before any physics
    with pytest.raises(ModelError, match="need at least 4 finite"):
        collision_shape(trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]), "triangle")


def test_a_collision_shape_has_the_mass_frame_of_its_hull():
    box = trimesh.creation.box((0.1, 0.06, 0.04))
    box.apply_transform(trimesh.transformations.rotation_matrix(0.3, [0, 0, 1]))
    box.apply_translation([0.2, 0.1, -0.05])
    s = collision_shape(box, "box")
    assert np.allclose(s.T_obj_from_body[:3, 3], [0.2, 0.1, -0.05])
    # Principal axes: the body's vertices are the box's corners, axis-aligned.
    assert np.allclose(np.sort(np.ptp(s.vertices_body, axis=0)), [0.04, 0.06, 0.1])
    assert np.allclose(np.sort(s.inertia_body), np.sort(s.volume_m3 / 12 * np.array(
        [0.06 ** 2 + 0.04 ** 2, 0.1 ** 2 + 0.04 ** 2, 0.1 ** 2 + 0.06 ** 2])))
    R = s.T_obj_from_body[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)


@pytest.mark.physics
def test_a_long_run_of_scenes_keeps_no_memory(pybullet):
    """Each scene's physics leaves nothing behind: no Python object per call
    (pybullet 3.2.7 kept every vertex list it was handed, 400 KiB a scene)."""
    import gc

    shapes = [collision_shape(m, f"m{i}") for i, m in enumerate(scene_meshes()[:3])]
    room = Room(1.0, 0.3)
    for seed in range(2):
        settle(shapes, room, seed, mode="drop")
    gc.collect()
    before = len(gc.get_objects())
    for seed in range(10):
        settle(shapes, room, seed, mode="drop")
    gc.collect()
    assert (len(gc.get_objects()) - before) / 10 < 50


def test_the_body_frame_is_eighs_of_the_inertia_tensor():
    """trimesh's principal axes (rows) and moments are numpy's eigh of the hull's
    inertia tensor, bit for bit: the body frames, and so the scenes, of the
    hand-written eigh they replace (its third axis turned for a right-handed frame)."""
    for i, mesh in enumerate(scene_meshes()):
        s = collision_shape(mesh, f"m{i}")
        hull = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64), process=False).convex_hull
        moments, vectors = np.linalg.eigh(np.array(hull.moment_inertia, np.float64))
        if np.linalg.det(vectors) < 0:
            vectors[:, 2] = -vectors[:, 2]
        assert np.array_equal(s.T_obj_from_body[:3, :3], vectors), i
        assert np.array_equal(s.inertia_body, np.maximum(moments, 0.0)), i
        assert np.array_equal(s.vertices_body, (np.asarray(hull.vertices) - hull.center_mass) @ vectors), i


def test_spawned_rotations_are_normalised_gaussian_quaternions():
    """scipy's Rotation.random draws the normalised Gaussian 4-vectors that
    were drawn by hand (a uniform rotation), the same bits from the same
    generator, and leaves it in the same state: the x, y drawn next are too."""
    from pvnet_data.generation.physics import _spawn

    shapes = [collision_shape(m, f"m{i}") for i, m in enumerate(scene_meshes())]
    for seed in range(20):
        rng = np.random.default_rng(seed)
        quats, centres = _spawn(shapes, Room(), rng)
        hand = np.random.default_rng(seed)
        expected = hand.standard_normal((len(shapes), 4))
        expected /= np.linalg.norm(expected, axis=1, keepdims=True)
        assert np.array_equal(quats, expected), seed
        hand.uniform(-1.0, 1.0, (len(shapes), 2))  # the spawn square's x, y
        assert rng.random() == hand.random(), seed
