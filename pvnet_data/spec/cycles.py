"""The ``cycles:`` section of a spec: the settings of the Blender Cycles
backend (``renders.renderer: cycles``), read by the renderer factory and
ignored by pyrender. Documented in ``docs/spec.md`` and ``docs/cycles.md``.

The defaults are for training data on a CPU: 64 samples, no denoiser (so that
the same spec and seed give the same bytes on any worker count), Cycles' own
light-path defaults but fewer total bounces, the film's Blackman-Harris filter
of 1.5 pixels (colour only: labels never come from the film).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BeforeValidator, Field

from pvnet_data.spec.types import _Frozen

__all__ = ["CYCLES_DEVICES", "CyclesSpec"]

#: Where Cycles path-traces: the CPU, or every CUDA or OptiX GPU Blender finds.
CYCLES_DEVICES = ("CPU", "CUDA", "OPTIX")


def _upper(value):
    """``cuda``, ``optix``, ``cpu`` as ``train --device`` takes them: any case."""
    return value.upper() if isinstance(value, str) else value


class CyclesSpec(_Frozen):
    samples: int = Field(64, ge=1, le=65536, description="path-tracing samples a pixel")
    #: Added to every render's own seed (each render's seed comes from its pose,
    #: so it is the same whichever worker draws it).
    seed: int = Field(0, ge=0, lt=2**31)
    #: OpenImageDenoise on the colour. Off by default: its result depends on the
    #: CPU's instruction set, so bytes may differ between machines.
    denoise: bool = False
    max_bounces: int = Field(8, ge=0, le=1024)
    diffuse_bounces: int = Field(4, ge=0, le=1024)
    glossy_bounces: int = Field(4, ge=0, le=1024)
    transmission_bounces: int = Field(8, ge=0, le=1024)
    transparent_max_bounces: int = Field(8, ge=0, le=1024)
    #: CPU threads of each worker's Blender; 0: the machine's cores shared among the workers.
    threads: int = Field(0, ge=0, le=1024)
    #: Checked before a job writes anything: Blender must find such a device (renderers.cycles_env.check_blender).
    device: Annotated[Literal[CYCLES_DEVICES], BeforeValidator(_upper)] = "CPU"
    #: Width in pixels of the film's Blackman-Harris filter (antialiasing of the colour).
    filter_width: float = Field(1.5, ge=0.01, le=10.0)
    #: Radius of the point and spot lamps, metres: soft shadows (0: hard).
    lamp_radius_m: float = Field(0.05, ge=0.0, le=10.0)
