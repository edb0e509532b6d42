"""Is an object's size plausible for the camera? Caught before rendering.

A mesh whose units are declared wrongly (a box in millimetres declared as
metres, a torus in metres declared as millimetres) renders without an error,
into samples whose masks are empty or whose camera sits inside the object. The
apparent size of an object of diameter ``D`` at distance ``d`` is about
``f D / d`` pixels; at the spec's nearest and farthest distances that bounds
what every sample can show:

* the camera always within the object's bounding sphere (``d_max <= D / 2``),
  or the object never more than a pixel across (``f D / d_min < 1``): no sample
  could be right, a :class:`~pvnet_data.errors.SpecError`;
* the object always larger than the image's diagonal, or never more than
  :data:`FEW_PIXELS` across: a warning.

Each message names the object, its diameter and its ``units`` field, and the
units that would give a plausible size.
"""

from __future__ import annotations

import logging
import math

from pvnet_data.assets.models import UNIT_SCALE
from pvnet_data.errors import SpecError

__all__ = ["FEW_PIXELS", "size_problems", "check_object_sizes"]

log = logging.getLogger(__name__)

#: An object never more than this many pixels across is warned about.
FEW_PIXELS = 8.0


def _apparent(diameter: float, distance: float, focal: float) -> float:
    return focal * diameter / distance


def _likely_units(diameter_m: float, units: str, distances: tuple[float, float], focal: float,
                  image_px: float) -> str | None:
    """The units under which the mesh would look a plausible size (a third of
    the image across at the middle distance, within a factor of ten), if other
    than ``units``."""
    raw = diameter_m / UNIT_SCALE[units]
    middle = sum(distances) / 2
    best, best_err = None, math.inf
    for u, scale in UNIT_SCALE.items():
        size = _apparent(raw * scale, middle, focal)
        err = abs(math.log(max(size, 1e-12) / (image_px / 3)))
        if err < best_err:
            best, best_err = u, err
    return best if best != units and best_err < math.log(10) else None


def size_problems(name: str, field: str, diameter_m: float, units: str, distance_m: tuple[float, float],
                  distance_field: str, K, width: int, height: int, scale: tuple[float, float] = (1.0, 1.0)
                  ) -> tuple[list[str], list[str]]:
    """``(errors, warnings)`` about an object of ``diameter_m`` seen from the
    distances ``distance_m`` (divided by the composites' ``scale``) through
    ``K`` in a ``width`` x ``height`` image."""
    focal = (float(K[0][0]) + float(K[1][1])) / 2
    d_min, d_max = distance_m[0] / scale[1], distance_m[1] / scale[0]
    near, far = _apparent(diameter_m, d_min, focal), _apparent(diameter_m, d_max, focal)
    diagonal = math.hypot(width, height)
    guess = _likely_units(diameter_m, units, (d_min, d_max), focal, min(width, height))
    hint = f"; is the mesh in {guess}? Set {field}.units to the units of the mesh file" if guess else \
        f"; check {field}.units (the units of the mesh file) and {distance_field}"
    what = f"{name} has a diameter of {diameter_m:.6g} m with units: {units}"
    errors, warnings = [], []
    if d_max <= diameter_m / 2:
        errors.append(f"{what}, but {distance_field} is at most {d_max:g} m, so the camera is always inside the "
                      f"object's bounding sphere and no sample could show it whole{hint}")
    elif near < 1.0:
        errors.append(f"{what}: even at the nearest distance ({d_min:g} m) it is {near:.2g} pixels across, so every "
                      f"mask would be empty{hint}")
    elif far > diagonal:
        warnings.append(f"{what}: even at the farthest distance ({d_max:g} m) it is about {far:.0f} pixels across, "
                        f"more than the image's diagonal ({diagonal:.0f}), so no sample shows it whole{hint}")
    elif near < FEW_PIXELS:
        warnings.append(f"{what}: even at the nearest distance ({d_min:g} m) it is only about {near:.1f} pixels "
                        f"across{hint}")
    return errors, warnings


def check_object_sizes(spec, models) -> None:
    """Raise a :class:`~pvnet_data.errors.SpecError` for an object no render or
    composite of ``spec`` could show, and log a warning for one it would show
    implausibly small or large (``models``: the spec's objects, loaded, in order)."""
    views = [("renders.viewpoints.distance_m", spec.renders.viewpoints.distance_m, (1.0, 1.0))] \
        if spec.renders.count else []
    comp = spec.composites
    if comp is not None and comp.count:
        vp = spec.composite_viewpoints
        where = "composites.viewpoints.distance_m" if comp.viewpoints else "renders.viewpoints.distance_m"
        views.append((where, vp.distance_m, comp.scale))
    if spec.scenes is not None and spec.scenes.count:
        views.append(("scenes.cameras.distance_m", spec.scenes.cameras.distance_m, (1.0, 1.0)))
    for i, (obj, model) in enumerate(zip(spec.objects, models)):
        seen = set()
        for distance_field, distances, scale in views:
            errors, warnings = size_problems(obj.name, f"objects[{i}]", model.info.diameter, obj.units, distances,
                                             distance_field, spec.camera.K, spec.camera.width, spec.camera.height,
                                             scale)
            if errors:
                raise SpecError(spec.source, f"objects[{i}].units", errors[0])
            for w in warnings:
                if w not in seen:
                    seen.add(w)
                    log.warning("%s: %s", spec.source, w)
