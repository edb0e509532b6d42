"""The ``cycles:`` section (pvnet_data.spec.cycles): the Cycles backend's
settings, each bad one named; the device in any case."""

from __future__ import annotations

import pytest

from pvnet_data.spec import CYCLES_DEVICES, CyclesSpec, load_spec


@pytest.mark.parametrize("override, field, words", [
    ("cycles.samples=0", "cycles.samples", "greater than or equal to 1"),
    ("cycles.device=metal", "cycles.device", "'CPU', 'CUDA' or 'OPTIX'"),
    ("cycles.seed=-1", "cycles.seed", "greater than or equal to 0"),
    ("cycles.filter_width=0", "cycles.filter_width", "greater than or equal to 0.01"),
    ("cycles.bounces=3", "cycles.bounces", "unknown key"),
])
def test_bad_fields_are_named(named_both_ways, override, field, words):
    named_both_ways(override, field, words)


@pytest.mark.parametrize("written, device", [("cpu", "CPU"), ("Cuda", "CUDA"), ("OPTIX", "OPTIX"), ("optix", "OPTIX")])
def test_the_device_is_read_in_any_case(write_spec, written, device):
    assert load_spec(write_spec(), [f"cycles.device={written}"]).cycles.device == device


def test_the_defaults_are_cpu_without_a_denoiser():
    """The same bytes on any worker count: no denoiser (its result depends on the CPU)."""
    c = CyclesSpec()
    assert (c.device, c.denoise, c.samples, c.threads) == ("CPU", False, 64, 0)
    assert c.device in CYCLES_DEVICES
