"""Nothing lost: every command's output passes one guard (pvnet_data.store.outputs).

The unit tests need nothing but the file system; the job-level ones run the real
commands' library functions with the ray-cast renderer (no OpenGL), and the
command-line ones the cases a user met, each asserting the message and that
nothing was deleted or half-written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from pvnet_data import open_dataset, render_dataset
from pvnet_data.errors import OutputError
from pvnet_data.spec import load_spec
from pvnet_data.store.outputs import (DATASET, MARKER, RUN, claim_output, claim_output_file, remove_ours,
                                      staged_output)

from conftest import tiny_spec_dict


def _tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` and its bytes: what must survive a refusal."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# -- the guard alone --------------------------------------------------------------------------


def test_absent_and_empty_folders_are_free(tmp_path):
    assert claim_output(tmp_path / "new", "export") is False
    (tmp_path / "empty").mkdir()
    assert claim_output(tmp_path / "empty", "export", overwrite=True) is False


def test_a_plain_file_is_never_replaced(tmp_path):
    f = tmp_path / "afile.txt"
    f.write_text("mine")
    for overwrite in (False, True):
        with pytest.raises(OutputError, match=r"afile\.txt: --out is a file, not a folder.*never replaces a file"):
            claim_output(f, "export", overwrite=overwrite)
    with pytest.raises(OutputError, match=r"afile\.txt is a file, not a folder"):
        claim_output(f / "sub", "export")  # a folder under a file
    assert f.read_text() == "mine"


@pytest.mark.parametrize("where, how", [(".", "is"), ("..", "holds"), ("inside", "lies inside")])
def test_an_input_is_never_an_output(tmp_path, where, how):
    source = tmp_path / "parent" / "ds"
    source.mkdir(parents=True)
    out = {".": source, "..": source.parent, "inside": source / "trunc"}[where]
    for overwrite in (False, True):
        with pytest.raises(OutputError, match=rf"--out {how} the input.*nothing was written"):
            claim_output(out, "export", inputs=[source], overwrite=overwrite)
    with pytest.raises(OutputError, match=r"output\.dir holds the input .*spec\.yaml"):
        (tmp_path / "spec.yaml").write_text("schema: 1\n")
        claim_output(tmp_path, DATASET, inputs=[tmp_path / "spec.yaml"], option="output.dir", resumable=True)


def test_a_folder_of_the_users_is_refused_naming_its_files(tmp_path):
    out = tmp_path / "thesis"
    out.mkdir()
    for name in ("thesis.tex", "a.bib", "b.png", "c.txt", "d.txt"):
        (out / name).write_text(name)
    with pytest.raises(OutputError, match=r"holds files pvnet-data did not write \(a\.bib, b\.png, c\.txt, d\.txt "
                                          r"and 1 more\); refusing to write there even with --overwrite"):
        claim_output(out, "export", overwrite=True)
    # A file deep inside is named by its path, not by the folder at the top.
    deep = tmp_path / "deep"
    (deep / "a" / "b").mkdir(parents=True)
    (deep / "a" / "b" / "thesis.tex").write_text("x")
    with pytest.raises(OutputError, match=r"did not write \(a/b/thesis\.tex\)"):
        claim_output(deep, DATASET, resumable=True)


def test_overwrite_replaces_only_what_we_wrote(tmp_path):
    out = tmp_path / "export"
    with staged_output(out, False, kind="export", format="bop") as tmp:
        (tmp / "camera.json").write_text("{}")
        (tmp / "train" / "000001").mkdir(parents=True)
        (tmp / "train" / "000001" / "scene_gt.json").write_text("{}")
    marker = json.loads((out / MARKER).read_text())
    assert marker == {"kind": "export", "format": "bop", "files": ["camera.json", "train/000001/scene_gt.json"],
                      "folders": ["train", "train/000001"]}
    with pytest.raises(OutputError, match="holds an earlier export; pass --overwrite"):
        claim_output(out, "export")
    assert claim_output(out, "export", overwrite=True) is True
    with pytest.raises(OutputError, match="holds an export of pvnet-data, not a report"):
        claim_output(out, "report", overwrite=True)
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match=r"--overwrite replaces only what pvnet-data wrote, and --out also holds "
                                          r"notes\.txt"):
        with staged_output(out, True, kind="export"):
            pytest.fail("must not be reached")
    assert (out / "notes.txt").read_text() == "mine" and (out / "camera.json").is_file()
    (out / "notes.txt").unlink()
    (out / "train" / "000001" / "mine.txt").write_text("mine")  # deep inside: still the user's
    with pytest.raises(OutputError, match=r"also holds train/000001/mine\.txt"):
        claim_output(out, "export", overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["export"]  # no staging folder left


def test_a_folder_with_a_strangers_dataset_json_or_settings_json_is_not_ours(tmp_path):
    for name in ("dataset.json", "settings.json"):
        folder = tmp_path / name.split(".")[0]
        folder.mkdir()
        (folder / name).write_text('{"mine": true}')
        (folder / "model.pt").write_bytes(b"my weights")
        for overwrite in (False, True):
            with pytest.raises(OutputError, match="holds files pvnet-data did not write"):
                claim_output(folder, DATASET if name == "dataset.json" else RUN, overwrite=overwrite,
                             resumable=True)


def test_a_data_set_holds_only_its_own_files(tmp_path):
    root = tmp_path / "ds"
    (root / "renders").mkdir(parents=True)
    (root / "models").mkdir()
    (root / "renders" / "shard-00000.h5").write_bytes(b"x")
    (root / "models" / "obj_000001.ply").write_bytes(b"ply")
    (root / "dataset.json").write_text(json.dumps({"format": "pvnet-data/dataset", "parts": {"renders": {},
                                                                                             "../victim": {}}}))
    (tmp_path / "victim").mkdir()
    (tmp_path / "victim" / "thesis.tex").write_text("mine")
    assert claim_output(root, DATASET, overwrite=True, resumable=True) is True
    user = {"README.txt": "top", "renders/notes.txt": "in a part", "models/mine.txt": "beside the models"}
    for rel, text in user.items():
        (root / rel).write_text(text)
    with pytest.raises(OutputError, match=r"also holds README\.txt, models/mine\.txt, renders/notes\.txt"):
        claim_output(root, DATASET, overwrite=True, resumable=True)
    remove_ours(root, DATASET)  # what the user put anywhere stays; so does a sibling a manifest names
    assert sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()) == sorted(user)
    assert (tmp_path / "victim" / "thesis.tex").read_text() == "mine"


def test_a_file_output_is_replaced_only_when_ours(tmp_path):
    ours = tmp_path / "grid.png"
    ours.write_bytes(b"ours")
    theirs = tmp_path / "photo.png"
    theirs.write_bytes(b"theirs")
    is_ours = lambda p: p.read_bytes() == b"ours"  # noqa: E731
    with pytest.raises(OutputError, match="holds an earlier preview; pass --overwrite"):
        claim_output_file(ours, (".png",), is_ours, what="preview")
    claim_output_file(ours, (".png",), is_ours, overwrite=True, what="preview")
    with pytest.raises(OutputError, match="is not a preview pvnet-data wrote; refusing to replace it even with"):
        claim_output_file(theirs, (".png",), is_ours, overwrite=True, what="preview")
    with pytest.raises(OutputError, match=r"expected a \.png file name for the preview, got 'thesis\.tex'"):
        claim_output_file(tmp_path / "thesis.tex", (".png",), is_ours, what="preview")
    with pytest.raises(OutputError, match="is a folder; expected the name of the preview"):
        (tmp_path / "dir.png").mkdir()
        claim_output_file(tmp_path / "dir.png", (".png",), is_ours, what="preview")
    with pytest.raises(OutputError, match="lies inside the input"):
        claim_output_file(tmp_path / "ds" / "grid.png", (".png",), is_ours, inputs=[tmp_path / "ds"])


# -- the commands' library functions, rendered by ray casting -----------------------------------


@pytest.fixture
def raycast_dataset(tmp_path):
    """A tiny data set (renders and composites) made by the real render job with
    the ray-cast renderer; returns (spec file, data set folder)."""
    pytest.importorskip("embreex", reason="the ray-cast renderer needs embreex (the test extra)")
    from raycast import RaycastFactory

    spec_file = tmp_path / "spec.yaml"
    spec_file.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "ds", **{"renders.count": 8,
                                                                           "composites": {"count": 4}})))
    root = render_dataset(load_spec(spec_file), RaycastFactory(), workers=1, progress=False)
    return spec_file, root


def test_truncate_into_its_source_deletes_nothing(raycast_dataset, tmp_path):
    from raycast import RaycastFactory

    from pvnet_data import TruncateSettings, truncate_dataset

    _, root = raycast_dataset
    before = _tree(root)
    for out, how in ((root, "is"), (root / "trunc", "lies inside"), (root.parent, "holds")):
        settings = TruncateSettings(source=root / "renders", out=out, visible=(0.4, 0.6), size=(64, 64), seed=0,
                                    shard_size=4, image_format="png")
        with pytest.raises(OutputError, match=rf"--out {how} the input"):
            truncate_dataset(settings, RaycastFactory(), overwrite=True, progress=False)
        assert _tree(root) == before
    assert not (root / "trunc").exists()


def test_render_overwrite_keeps_the_users_files_and_refuses_theirs(raycast_dataset, tmp_path):
    from raycast import RaycastFactory

    spec_file, root = raycast_dataset
    other = load_spec(spec_file, ["renders.count=4", "composites=null"])
    with pytest.raises(Exception, match="made from other inputs or settings.*another output.dir or pass --overwrite"):
        render_dataset(other, RaycastFactory(), progress=False)
    (root / "notes.txt").write_text("mine")
    before = _tree(root)
    with pytest.raises(OutputError, match=r"output\.dir also holds notes\.txt"):
        render_dataset(other, RaycastFactory(), progress=False, overwrite=True)
    assert _tree(root) == before
    (root / "notes.txt").unlink()
    render_dataset(other, RaycastFactory(), progress=False, overwrite=True)
    assert sorted(p.name for p in root.iterdir()) == ["dataset.json", "models", "renders"]
    assert len(open_dataset(root)) == 4


def test_render_refuses_a_foreign_folder_before_writing(tmp_path):
    pytest.importorskip("embreex", reason="the ray-cast renderer needs embreex (the test extra)")
    from raycast import RaycastFactory

    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("mine")
    spec_file = tmp_path / "spec.yaml"
    spec_file.write_text(yaml.safe_dump(tiny_spec_dict(out, **{"renders.count": 2})))
    with pytest.raises(OutputError, match=r"output\.dir exists and holds files pvnet-data did not write "
                                          r"\(thesis\.tex\)"):
        render_dataset(load_spec(spec_file), RaycastFactory(), progress=False, overwrite=True)
    assert [p.name for p in out.iterdir()] == ["thesis.tex"]  # not even a lock file


def test_exports_into_an_input_or_a_users_folder_are_refused(raycast_dataset, tmp_path):
    from raycast import RaycastFactory

    from pvnet_data import export_bop, export_clean_pvnet

    _, root = raycast_dataset
    (root.parent / "notes.txt").write_text("mine")
    before = _tree(root.parent)
    for out in (root.parent, root, root / "renders" / "x"):
        with pytest.raises(OutputError, match="the input"):
            export_clean_pvnet(root, out, overwrite=True, progress=False)
        with pytest.raises(OutputError, match="the input"):
            export_bop(root, out, RaycastFactory(), overwrite=True, progress=False)
    assert _tree(root.parent) == before
    thesis = tmp_path / "thesis"
    thesis.mkdir()
    (thesis / "thesis.tex").write_text("mine")
    with pytest.raises(OutputError, match=r"holds files pvnet-data did not write \(thesis\.tex\)"):
        export_clean_pvnet(root, thesis, overwrite=True, progress=False)
    assert [p.name for p in thesis.iterdir()] == ["thesis.tex"] and (thesis / "thesis.tex").read_text() == "mine"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no staging folder left


def test_stats_report_is_staged_and_guarded(raycast_dataset, tmp_path):
    pytest.importorskip("matplotlib", reason="stats draws with matplotlib (the train extra)")
    from pvnet_data import write_report

    _, root = raycast_dataset
    page = write_report(root, tmp_path / "report")
    assert page.is_file() and json.loads((tmp_path / "report" / MARKER).read_text())["kind"] == "report"
    with pytest.raises(OutputError, match="holds an earlier report; pass --overwrite"):
        write_report(root, tmp_path / "report")
    write_report(root, tmp_path / "report", overwrite=True)
    with pytest.raises(OutputError, match="lies inside the input"):
        write_report(root, root / "report", overwrite=True)
    assert not (root / "report").exists()


def test_preview_is_marked_and_replaced_only_with_overwrite(raycast_dataset, tmp_path):
    from pvnet_data import write_preview
    from pvnet_data.reports.preview import is_preview

    _, root = raycast_dataset
    out = write_preview(root, tmp_path / "grid.png", count=2)
    assert is_preview(out)
    with pytest.raises(OutputError, match="holds an earlier preview; pass --overwrite"):
        write_preview(root, out, count=2)
    write_preview(root, out, count=2, overwrite=True)
    photo = tmp_path / "photo.png"
    photo.write_bytes(out.read_bytes()[:8] + b"not ours")
    with pytest.raises(OutputError, match="is not a preview pvnet-data wrote"):
        write_preview(root, photo, count=2, overwrite=True)
    assert photo.read_bytes().endswith(b"not ours")


def test_names_that_only_look_like_ours_are_the_users(tmp_path):
    root = tmp_path / "ds"
    (root / "renders").mkdir(parents=True)
    (root / "models").mkdir()
    (root / "dataset.json").write_text(json.dumps({"format": "pvnet-data/dataset", "parts": {"renders": {}}}))
    ours = ["renders/shard-00000.h5", "renders/shard-00001.h5.tmp-4242", "models/obj_000001.ply",
            "models/obj_000001.ply.tmp-17", "dataset.json.tmp-99"]
    theirs = ["renders/shard-00000 (my copy).h5", "renders/notes.tmp-backup", "models/obj_mybackup.ply",
              "models/obj_000001.ply.tmp-keep", "dataset.json.tmp-mynotes"]
    for rel in ours + theirs:
        (root / rel).write_text("x")
    from pvnet_data.store.outputs import foreign_files

    assert foreign_files(root, DATASET) == sorted(theirs)
    remove_ours(root, DATASET)
    assert sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()) == sorted(theirs)


def test_a_linked_part_folder_is_never_written_through(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "mesh.ply").write_text("the user's")
    root = tmp_path / "ds"
    root.mkdir()
    (root / "dataset.json").write_text(json.dumps({"format": "pvnet-data/dataset", "parts": {"renders": {}}}))
    (root / "models").symlink_to(elsewhere)
    for overwrite in (False, True):
        with pytest.raises(OutputError, match="whose models is a link to elsewhere"):
            claim_output(root, DATASET, overwrite=overwrite, resumable=True)


def test_the_users_folders_inside_an_export_are_kept_and_late_files_too(tmp_path):
    out = tmp_path / "export"
    with staged_output(out, False, kind="export") as tmp:
        (tmp / "rgb").mkdir()
        (tmp / "rgb" / "0.jpg").write_text("img")
        (tmp / "depth").mkdir()  # a folder of ours left empty
    assert claim_output(out, "export", overwrite=True) is True
    (out / "myresults" / "empty").mkdir(parents=True)
    with pytest.raises(OutputError, match=r"also holds myresults/, myresults/empty/"):
        claim_output(out, "export", overwrite=True)
    (out / "myresults" / "empty").rmdir()
    (out / "myresults").rmdir()
    with pytest.raises(OutputError, match=r"gained files pvnet-data did not write while it ran \(late\.txt\)"):
        with staged_output(out, True, kind="export") as tmp:
            (tmp / "new.txt").write_text("new")
            (out / "late.txt").write_text("the user's, written meanwhile")
    assert (out / "late.txt").is_file() and (out / "rgb" / "0.jpg").is_file() and not (out / "new.txt").exists()


def test_stats_through_the_command(raycast_dataset, tmp_path, capsys):
    pytest.importorskip("matplotlib", reason="stats draws with matplotlib (the train extra)")
    from pvnet_data_app import cli

    _, root = raycast_dataset
    assert cli.main(["stats", str(root), "--out", str(tmp_path / "report")]) == 0
    assert f"wrote {tmp_path / 'report' / 'index.html'}" in capsys.readouterr().out


def test_a_killed_commands_staging_folder_is_removed_next_time(tmp_path):
    import subprocess

    gone = subprocess.Popen(["true"])
    gone.wait()  # a pid that no longer runs: the killed command's
    out = tmp_path / "export"
    stale = tmp_path / f".export.tmp-{gone.pid}"
    (stale / "rgb").mkdir(parents=True)
    running = subprocess.Popen(["sleep", "30"])  # a command still at work beside it: its stage is kept
    try:
        busy = tmp_path / f".export.tmp-{running.pid}"
        busy.mkdir()
        kept = [busy, tmp_path / ".export.tmp-12x", tmp_path / ".other.tmp-1"]  # and folders of other names
        for folder in kept[1:]:
            folder.mkdir()
        with staged_output(out, False, kind="export") as tmp:
            (tmp / "a.txt").write_text("a")
        assert not stale.exists() and all(f.exists() for f in kept) and (out / "a.txt").is_file()
    finally:
        running.kill()
        running.wait()
