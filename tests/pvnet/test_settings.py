"""A training run's settings (pvnet_data.pvnet.settings), without torch: the
spec file's train section, --set overrides of it and of the spec, the options
over both, paths resolved against the spec file, and the data the spec makes
as train.data's default."""

from __future__ import annotations

import pytest
import yaml

from conftest import tiny_spec_dict


def test_set_applies_to_the_spec_files_train_section(tmp_path):
    """`--set train.X=...` (train --help's example) sets the spec file's train
    section, spec-level keys set the spec, and the file's relative paths
    still resolve against the spec file."""
    from pvnet_data.pvnet.settings import run_settings

    folder = tmp_path / "specs"
    folder.mkdir()
    d = tiny_spec_dict(tmp_path / "out")
    d["train"] = {"data": ["renders", "../other/renders"], "backbone_weights": "weights/r18.pth", "epochs": 3}
    spec = folder / "s.yaml"
    spec.write_text(yaml.safe_dump(d))
    for part in ("out/renders", "other/renders", "out2/renders"):
        (tmp_path / part).mkdir(parents=True)
    settings, data, val = run_settings(spec, ["train.epochs=10", "train.batch_size=4"])
    assert (settings.epochs, settings.batch_size) == (10, 4)
    assert data == [tmp_path / "out" / "renders", (tmp_path / "other" / "renders").resolve()] and val == []
    assert settings.backbone_weights == (folder / "weights" / "r18.pth").resolve()
    settings, data, _ = run_settings(spec, [f"output.dir={tmp_path / 'out2'}"], options={"epochs": 5})
    assert settings.epochs == 5 and data[0] == tmp_path / "out2" / "renders"
    settings, _, _ = run_settings(None, ["train.lr=0.01", "epochs=7"], data=[tmp_path / "out" / "renders"])
    assert (settings.lr, settings.epochs) == (0.01, 7)


def test_an_option_overrides_a_set_of_the_same_setting(tmp_path, write_spec):
    """As train --help says ("Options override both"): --epochs 1 wins over
    --set train.epochs=10, with a spec file or without one."""
    from pvnet_data.pvnet.settings import run_settings

    (tmp_path / "out" / "renders").mkdir(parents=True)
    data = [tmp_path / "out" / "renders"]
    spec = write_spec(**{"train.epochs": 7})
    for spec_file, kwargs in ((None, {"data": data}), (spec, {})):
        settings, _, _ = run_settings(spec_file, ["train.epochs=10", "train.lr=0.01"], options={"epochs": 1}, **kwargs)
        assert (settings.epochs, settings.lr) == (1, 0.01), spec_file
        settings, _, _ = run_settings(spec_file, ["train.epochs=10"], **kwargs)
        assert settings.epochs == 10
    settings, _, _ = run_settings(None, ["epochs=0"], data=data, options={"epochs": 3})  # the --set is overridden
    assert settings.epochs == 3
    with pytest.raises(Exception, match="^--epochs: .*got 0"):  # the option's own value is still checked
        run_settings(None, ["train.epochs=10"], data=data, options={"epochs": 0})


@pytest.mark.parametrize("changes, parts", [
    ({}, ["renders"]),
    ({"composites": {"count": 2}}, ["renders", "composites"]),
    ({"renders.count": 0, "scenes": {"count": 2, "views": 2}}, ["scenes"]),
    ({"scenes": {"count": 1, "views": 2}, "composites": {"count": 2}}, ["renders", "composites", "scenes"]),
])


def test_train_data_defaults_to_the_parts_the_spec_makes(tmp_path, write_spec, changes, parts):
    """A scenes-only spec trains on its scenes: train.data's default is what
    `pvnet-data render SPEC` makes (its plans), not renders and composites."""
    from pvnet_data.generation.render_job import spec_plans
    from pvnet_data.pvnet.settings import run_settings, spec_parts
    from pvnet_data.spec import load_spec

    spec = write_spec(**changes)
    assert spec_parts(load_spec(spec)) == [p.name for p in spec_plans(load_spec(spec))] == parts
    for part in ("renders", "composites", "scenes"):
        (tmp_path / "out" / part).mkdir(parents=True)
    _, data, _ = run_settings(spec)
    assert data == [tmp_path / "out" / p for p in parts]
    _, data, _ = run_settings(spec, ["train.data=[renders]"])  # given: taken as it is
    assert data == [tmp_path / "out" / "renders"]
