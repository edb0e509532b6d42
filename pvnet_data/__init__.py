"""pvnet-data: training and test data for 6DoF object pose estimation, after PVNet.

The library imports without OpenGL and without torch. Read data sets with
:func:`open_dataset`; make them with ``pvnet-data render SPEC``.
"""

from __future__ import annotations

__version__ = "0.1.0"


def open_dataset(path):
    """Open a data set folder (all its parts) or one part of it; see :mod:`pvnet_data.store.dataset`."""
    from pvnet_data.store.dataset import open_dataset as _open

    return _open(path)


__all__ = ["open_dataset", "__version__"]
