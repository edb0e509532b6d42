"""The bundled PVNet: model, training, voting, PnP.

Importing this package loads nothing heavy; its modules import torch where
they need it (``model``, ``train``, ``voting``), so that ``pvnet_data`` stays
usable without torch.
"""
