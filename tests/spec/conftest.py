"""What the spec's tests share: that a bad field is named the same way whether
it comes from the spec file or from a --set override."""

from __future__ import annotations

import pytest
import yaml

from pvnet_data.errors import SpecError
from pvnet_data.spec import load_spec


@pytest.fixture
def named_both_ways(write_spec):
    """named_both_ways(override, field, words): the override ``KEY=VALUE`` is
    refused naming the --set item, then ``field`` and the file it sets; the same
    value written in the file is refused naming the file and ``field``; both
    messages hold ``words``."""

    def check(override: str, field: str, words: str) -> None:
        path = write_spec()
        with pytest.raises(SpecError) as e:
            load_spec(path, ["renders.count=3", override])
        msg = str(e.value)
        assert msg.startswith(f"--set {override}: "), msg
        assert msg.endswith(f" (it sets {field} of {path})") and words in msg, msg
        key, _, raw = override.partition("=")
        written = write_spec("bad.yaml", **{key: yaml.safe_load(raw)})
        with pytest.raises(SpecError) as e:
            load_spec(written)
        assert str(e.value).startswith(f"{written}: {field}: ") and words in str(e.value), str(e.value)

    return check
