"""Tests of pvnet_data.formats, one file per module. A package, so that its
conftest.py (the fixtures its files share) is formats.conftest, never a second
top-level ``conftest`` that would shadow tests/conftest.py's helpers."""
