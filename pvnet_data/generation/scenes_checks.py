"""What a ``scenes:`` section can be known to fail at before anything is
written: :func:`check_scenes`, called when the part is planned
(:func:`pvnet_data.generation.scenes.scenes_plan`), raises
:class:`~pvnet_data.errors.SpecError` naming the spec file and the field.

Each check is of a scene the spec allows, not of one drawn: the spec's objects
at the largest count ``scenes.instances`` allows (the worst case; a long run
draws it sooner or later), without the distractors, whose count and size are
drawn too (they can only add to the objects' footprints). So a spec refused
here would fail at the first scene that draws that many, after some shards
were made:

* an object wider than the room;
* ``placement: drop``: the objects' mean footprints (a quarter of their hulls'
  surface areas, Cauchy) adding up to more than
  :data:`~pvnet_data.generation.physics.MAX_COVER` floors;
* ``placement: upright``: their upright footprints covering more than the
  spawn square;
* cameras that are always too near: the farthest camera from a target's
  centre plus that centre's distance to its nearest hull vertex less than
  ``cameras.min_distance_m``, so that some vertex of the target is nearer;
* cameras that cannot be inside the room: no distance and elevation in
  ``scenes.cameras``' ranges puts one inside the walls, above the floor and
  under the ceiling even from the most favourable point of interest (the
  floor's centre); then every view would be skipped.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from pvnet_data.assets.models import spec_models
from pvnet_data.errors import SpecError
from pvnet_data.generation.physics import MAX_COVER, collision_shape

__all__ = ["check_scenes", "CAMERA_MARGIN_M"]

#: Cameras keep this far inside the walls, the floor and the ceiling.
CAMERA_MARGIN_M = 0.02


def check_scenes(spec) -> None:
    """Raise SpecError (the spec file, the field) for a ``scenes:`` section that
    cannot be made (module docstring); nothing for one that can, or none."""
    sc = spec.scenes
    if sc is None or sc.count <= 0:
        return
    _check_cameras(spec)
    models = spec_models(spec)
    if not models:
        return
    _check_camera_distance(spec, models)
    most = int(sc.instances[1])
    n = most * len(models)
    at_most = (f"at the largest count scenes.instances allows ({most} of each of the {len(models)} objects, "
               f"{n} in all; the worst case, which a long run draws)")
    shapes = [collision_shape(m.mesh, m.info.name) for m in models]
    for s in shapes:
        if 2.0 * s.radius_m > sc.room.size_m:
            raise SpecError(spec.source, "scenes.room.size_m", f"{s.name} ({2e3 * s.radius_m:.0f} mm across) does "
                                                               f"not fit in a room of {sc.room.size_m} m")
    if sc.placement == "drop":
        cover = most * sum(s.mean_footprint_m2 for s in shapes) / sc.room.size_m ** 2
        if cover > MAX_COVER:
            raise SpecError(spec.source, "scenes.instances",
                            f"{at_most}, the objects alone cover {cover:.1f} floors of the {sc.room.size_m} m room on "
                            f"average (at most {MAX_COVER:g}): fewer scenes.instances or a larger scenes.room.size_m")
        return
    area = sc.spawn_side_m ** 2
    feet = [ConvexHull((np.asarray(s.hull.vertices) @ s.R_rest_from_obj.T)[:, :2]).volume for s in shapes]
    total = most * sum(feet)
    if total > area:
        field = "scenes.spawn_size_m" if sc.spawn_size_m is not None else "scenes.instances"
        raise SpecError(spec.source, field,
                        f"{at_most}, the objects' upright footprints alone cover {total:.4g} m^2, more than the spawn "
                        f"square of {sc.spawn_side_m:g} m ({area:.4g} m^2): fewer scenes.instances or a larger "
                        "scenes.spawn_size_m (at most scenes.room.size_m)")


def _check_cameras(spec) -> None:
    """Whether some camera of the ranges fits in the room from the floor's
    centre: its horizontal reach within the walls (the diagonal, the most
    room there is) and its height between the floor and the ceiling."""
    sc = spec.scenes
    cams, room = sc.cameras, sc.room
    reach = np.sqrt(2.0) * (room.size_m / 2.0 - CAMERA_MARGIN_M)
    low, high = CAMERA_MARGIN_M, room.height_m - CAMERA_MARGIN_M
    d = float(cams.distance_m[0])  # the nearest camera fits where any does
    el = np.radians(np.linspace(cams.elevation_deg[0], cams.elevation_deg[1], 721))
    horizontal, up = d * np.cos(el), d * np.sin(el)
    # The point of interest is a target's centre: at least on the floor, at most under the ceiling.
    fits = (horizontal < reach) & (up < high) & (up > low - high)
    if not fits.any():
        raise SpecError(spec.source, "scenes.cameras.distance_m",
                        f"no camera {d:g} m or more from a point of interest, at elevations "
                        f"{cams.elevation_deg[0]:g} to {cams.elevation_deg[1]:g} degrees, fits inside a room of "
                        f"{room.size_m:g} x {room.size_m:g} x {room.height_m:g} m ({CAMERA_MARGIN_M * 100:g} cm inside "
                        "its walls, floor and ceiling), even from the floor's centre: every view would be skipped; "
                        "nearer cameras (scenes.cameras.distance_m) or a larger scenes.room")


def _check_camera_distance(spec, models) -> None:
    """Whether some camera can keep ``cameras.min_distance_m`` from every
    object: a camera ``d`` from a target's centre has a vertex of the target
    within ``d`` plus the centre's distance to its nearest vertex."""
    cams = spec.scenes.cameras
    reach = max(float(cams.distance_m[1]) + float(np.linalg.norm(m.hull_vertices - m.info.center_3d, axis=1).min())
                for m in models)
    if reach < cams.min_distance_m:
        raise SpecError(spec.source, "scenes.cameras.min_distance_m",
                        f"every camera would be nearer than {cams.min_distance_m:g} m to its target (at most "
                        f"{cams.distance_m[1]:g} m from the target's centre, {reach:.3g} m from its nearest vertex): "
                        "every view would be skipped; a smaller scenes.cameras.min_distance_m or farther "
                        "scenes.cameras.distance_m")
