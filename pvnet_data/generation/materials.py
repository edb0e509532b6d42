"""Materials: what an instance's surface is made of, and the one rule by which
every backend applies it.

A mesh brings its own glTF metallic-roughness material (as pyrender reads a
``trimesh`` mesh: a base colour factor, a base colour texture, vertex colours,
roughness and metallic). What a pixel's base colour is, on every backend, is

    base colour = factor x texture x vertex colour

(the texture and the vertex colours sRGB-decoded, each only where the mesh has
one). A :class:`Material` (drawn per instance from a
:class:`pvnet_data.spec.scenes.MaterialSpec` by :func:`draw_material`) changes
that for one instance: the factor's RGB times ``color_scale``, clipped to
[0, 1], and roughness and metallic set where given (None: the mesh's own).
:meth:`Material.apply` is that rule, on a mesh's own :class:`Factors`; a
backend reads the mesh's factors (:meth:`Factors.of`), applies the material
and hands the result to its shader, and nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Factors", "Material", "apply_material", "draw_material", "texture_bytes"]


@dataclass(frozen=True, eq=False)
class Factors:
    """A glTF metallic-roughness material's factors: ``base_color`` (4,) RGBA
    float64 (linear), ``roughness`` and ``metallic`` in [0, 1]."""

    base_color: np.ndarray
    roughness: float
    metallic: float

    @classmethod
    def of(cls, material) -> "Factors":
        """The factors of a glTF material as pyrender holds it (its
        ``baseColorFactor``, ``roughnessFactor``, ``metallicFactor``), glTF's
        defaults (white, 1, 1) where it has none."""
        base = getattr(material, "baseColorFactor", None)
        roughness = getattr(material, "roughnessFactor", None)
        metallic = getattr(material, "metallicFactor", None)
        return cls(np.asarray(base if base is not None else [1.0, 1.0, 1.0, 1.0], np.float64),
                   float(roughness) if roughness is not None else 1.0,
                   float(metallic) if metallic is not None else 1.0)

    def params(self) -> dict:
        """The factors as JSON numbers: the base colour's RGB, roughness, metallic."""
        return {"base_color": self.base_color[:3].tolist(), "roughness": float(self.roughness),
                "metallic": float(self.metallic)}


@dataclass(frozen=True)
class Material:
    """An instance's material: its base colour (texture or vertex colours)
    times ``color_scale``, and roughness and metallic (None: the mesh's own)."""

    color_scale: tuple = (1.0, 1.0, 1.0)
    roughness: float | None = None
    metallic: float | None = None

    def apply(self, own: Factors) -> Factors:
        """The factors of a mesh of ``own`` factors in this material: the base
        colour's RGB scaled and clipped to [0, 1] (its alpha kept), roughness
        and metallic replaced where this material sets them."""
        base = np.array(own.base_color, np.float64)
        base[:3] = np.clip(base[:3] * np.asarray(self.color_scale), 0.0, 1.0)
        return Factors(base, own.roughness if self.roughness is None else float(self.roughness),
                       own.metallic if self.metallic is None else float(self.metallic))

    def params(self) -> dict:
        return {"color_scale": list(self.color_scale), "roughness": self.roughness, "metallic": self.metallic}


def apply_material(material: Material | None, own: Factors) -> Factors:
    """``own`` in ``material``; ``own`` itself when there is none (the mesh's own material)."""
    return own if material is None else material.apply(own)


def texture_bytes(source: np.ndarray) -> np.ndarray:
    """A base colour texture as uint8 (as it was read, or floats in [0, 1] or
    [0, 255] rounded), the form every backend uploads."""
    source = np.asarray(source)
    if source.dtype == np.uint8:
        return source
    return np.clip(np.rint(source * (255.0 if source.max() <= 1.0 else 1.0)), 0, 255).astype(np.uint8)


def draw_material(rng: np.random.Generator, spec) -> Material:
    """An instance's material drawn from a :class:`pvnet_data.spec.scenes.MaterialSpec`."""
    j = spec.color_jitter
    scale = tuple(float(v) for v in rng.uniform(1.0 - j, 1.0 + j, size=3)) if j > 0 else (1.0, 1.0, 1.0)
    roughness = float(rng.uniform(*spec.roughness)) if spec.roughness is not None else None
    metallic = float(rng.uniform(*spec.metallic)) if spec.metallic is not None else None
    return Material(scale, roughness, metallic)
