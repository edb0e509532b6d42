"""Tests of pvnet_data.spec, one file per section. A package, so that its test
files may share their names with those of other folders (test_scenes.py,
test_composites.py, ...): pytest imports them as spec.test_<name>."""
