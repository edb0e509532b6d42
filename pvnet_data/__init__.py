"""pvnet-data: training and test data for 6DoF object pose estimation, after PVNet.

The library imports without OpenGL and without torch. Read data sets with
:func:`open_dataset`; make them with ``pvnet-data render SPEC`` or, from
Python, :func:`render_dataset` with a renderer factory (``renderers/``).

The public names below are loaded on first use, so that ``import pvnet_data``
stays light; the layers are described in ``docs/architecture.md``.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_PUBLIC = {
    "open_dataset": "pvnet_data.store.dataset",
    "Dataset": "pvnet_data.store.dataset",
    "read_manifest": "pvnet_data.store.manifest",
    "Manifest": "pvnet_data.store.manifest",
    "load_spec": "pvnet_data.spec",
    "DatasetSpec": "pvnet_data.spec",
    "load_model": "pvnet_data.assets.models",
    "render_dataset": "pvnet_data.generation.render_job",
    "TruncateSettings": "pvnet_data.generation.truncation",
    "truncate_dataset": "pvnet_data.generation.truncation",
    "ImportSettings": "pvnet_data.formats.common",
    "import_dataset": "pvnet_data.formats.real",
    "export_bop": "pvnet_data.formats.bop_export",
    "export_clean_pvnet": "pvnet_data.formats.linemod",
    "export_linemod": "pvnet_data.formats.linemod",
    "inspect_dataset": "pvnet_data.reports.inspect",
    "write_report": "pvnet_data.reports.stats",
    "write_preview": "pvnet_data.reports.preview",
    "PvnetDataError": "pvnet_data.errors",
    "SpecError": "pvnet_data.errors",
    "DatasetError": "pvnet_data.errors",
    "ModelError": "pvnet_data.errors",
    "OutputError": "pvnet_data.errors",
}

__all__ = ["__version__", *_PUBLIC]


def __getattr__(name: str):
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'pvnet_data' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(__all__)
