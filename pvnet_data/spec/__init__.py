"""Dataset spec files: YAML loaded once into frozen, typed objects.

``load_spec(path, overrides)`` reads a recipe, applies ``--set a.b=value``
overrides, validates everything and returns a :class:`DatasetSpec`; every
problem is a :class:`~pvnet_data.errors.SpecError` naming the file, the field
and what was expected. The fields are documented in ``docs/spec.md``. One
module per section, so that where a field lives is where its name says:

==================  ==========================================================
``types``           the building blocks: a frozen model, a checked range
``objects``         ``objects:``, ``keypoints:`` (meshes, units, symmetries)
``renders``         ``camera:``, ``backgrounds:``, ``renders:``
``composites``      ``composites:``
``scenes``          ``scenes:`` and the material ranges every part draws from
``cycles``          ``cycles:`` (the Blender Cycles backend's settings)
``train``           ``train:`` (the bundled PVNet)
``dataset``         :class:`DatasetSpec`, every section together
``bop``             ``objects: {bop_models: DIR}`` expanded to its objects;
                    distractors from a BOP models folder (``DistractorSource``)
``overrides``       ``--set a.b=value``
``loading``         :func:`load_spec`, :func:`parse_spec` and the file checks
``hashing``         :func:`spec_hash`: what of a spec decides its samples
==================  ==========================================================
"""

from __future__ import annotations

from pvnet_data.spec.bop import DistractorSource
from pvnet_data.spec.composites import BLEND_MODES, CompositeSpec, DistractorSpec, PoolSpec
from pvnet_data.spec.cycles import CYCLES_DEVICES, CyclesSpec
from pvnet_data.spec.dataset import SCHEMA_VERSION, DatasetSpec, OutputSpec
from pvnet_data.spec.hashing import LATER_OPTIONS, canonical_json, spec_hash
from pvnet_data.spec.loading import field_range, load_spec, parse_spec
from pvnet_data.spec.objects import MESH_SUFFIXES, ContinuousSymmetry, KeypointSpec, ObjectSpec, SymmetrySpec
from pvnet_data.spec.renders import (RENDERERS, SHADINGS, BackgroundSpec, CameraSpec, LightingSpec, RenderSpec,
                                     ViewpointSpec)
from pvnet_data.spec.scenes import (MaterialSpec, SceneCameraSpec, SceneDistractorSpec, SceneLightsSpec, SceneRoomSpec,
                                    ScenesSpec)
from pvnet_data.spec.train import AugmentSpec, TrainSpec

__all__ = ["load_spec", "parse_spec", "field_range", "spec_hash", "canonical_json", "LATER_OPTIONS", "SCHEMA_VERSION",
           "DatasetSpec", "OutputSpec", "ObjectSpec", "SymmetrySpec", "ContinuousSymmetry", "KeypointSpec",
           "MESH_SUFFIXES", "CameraSpec", "BackgroundSpec", "ViewpointSpec", "LightingSpec", "RenderSpec", "SHADINGS",
           "RENDERERS", "CompositeSpec", "DistractorSource", "DistractorSpec", "PoolSpec", "BLEND_MODES", "MaterialSpec", "ScenesSpec",
           "SceneRoomSpec", "SceneLightsSpec", "SceneCameraSpec", "SceneDistractorSpec", "CyclesSpec",
           "CYCLES_DEVICES", "AugmentSpec", "TrainSpec"]
