"""Tests of the bundled PVNet (pvnet_data.pvnet), one file per module. A
package, so that its files may share names with other folders' (test_objects.py
beside tests/spec/test_objects.py, test_train.py beside tests/spec/test_train.py),
and so that its conftest.py is pvnet.conftest, not a second top-level conftest."""
