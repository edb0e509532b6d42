"""train, evaluate and predict refuse what they cannot do in the project's words:
one line naming the option, the override or the file and field, what was
expected, no pydantic dump, no traceback, no advice to unpickle a file; and
nothing written when they refuse (no run folder, no results or predictions
folder). Only one test trains (a step at 32x32): the refusals come first."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from pvnet_data_app import cli

BAD = ("Traceback", "validation error", "pydantic", "weights_only", "WARN", "findDecoder")


def refused(capfd, command: str, *args) -> str:
    """Run ``pvnet-data COMMAND ARGS`` in this process; it must exit 2 with one
    line ``pvnet-data COMMAND: error: ...`` on stderr, which is returned
    without its prefix."""
    rc = cli.main([command, *map(str, args)])
    out, err = capfd.readouterr()
    assert rc == 2, (out, err)
    lines = err.strip().splitlines()
    prefix = f"pvnet-data {command}: error: "
    assert len(lines) == 1 and lines[0].startswith(prefix), err
    assert not any(b in err for b in BAD), err
    return lines[0][len(prefix):]


def tree(folder):
    """Every file under ``folder`` with its bytes and modification time."""
    return {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(folder.rglob("*")) if p.is_file()}


class _Payload:
    """Stands for any object a tampered file could make torch.load build."""

    def __reduce__(self):
        return (print, ("this ran while loading",))


@pytest.fixture
def bad_models(tmp_path):
    """Files given as --model that are not pvnet-data model files."""
    torch = pytest.importorskip("torch")
    rnd = tmp_path / "random.pt"
    rnd.write_bytes(b"\x00" + np.random.default_rng(0).bytes(4095))
    text = tmp_path / "notes.pt"
    text.write_text("not a model\n")
    pickled = tmp_path / "pickled.pt"
    torch.save({"model": {}, "classes": {}, "extra": _Payload()}, pickled)
    return {"random bytes": rnd, "a text file": text, "a pickled object": pickled}


@pytest.fixture
def image(tmp_path):
    import cv2

    path = tmp_path / "img.png"
    cv2.imwrite(str(path), np.full((48, 64, 3), 90, np.uint8))
    return path


# ---------------------------------------------------------------------------------------------- train options


@pytest.mark.torch
@pytest.mark.parametrize("args, starts, says", [
    (["--epochs", "0"], "--epochs: ", "got 0"),
    (["--batch-size", "0"], "--batch-size: ", "got 0"),
    (["--steps-per-epoch", "0"], "--steps-per-epoch: ", "got 0"),
    (["--workers", "-1"], "--workers: ", "got -1"),
    (["--input-size", "60x60"], "--input-size: ", "each a multiple of 8 and at least 32"),
    (["--input-size", "16x16"], "--input-size: ", "got '16x16'"),
    (["--input-size", "source"], "--input-size: ", "one fixed size"),
    (["--input-size", "wide"], "--input-size: ", "expected WIDTHxHEIGHT"),
    (["--prefetch-factor", "0"], "--prefetch-factor: ", "got 0"),
    (["--set", "train.epochs=0"], "--set train.epochs=0: ", "got 0"),
    (["--set", "epochs=0"], "--set epochs=0: ", "got 0"),
    (["--set", "train.epochs=10", "--set", "train.epochs=-2"], "--set train.epochs=-2: ", "got -2"),
    (["--set", "train.augment.rotate_p=2"], "--set train.augment.rotate_p=2: ", "got 2"),
    (["--set", "train.nosuch=1"], "--set train.nosuch=1: ", "unknown key (check its spelling; docs/training.md lists"),
    (["--set", "renders.count=3"], "--set renders.count=3: ", "only train settings"),
    (["--set", "noequals"], "--set noequals: ", "expected KEY=VALUE"),
    (["--set", "train.epochs=[1"], "--set train.epochs=[1: ", "not valid YAML"),
    (["--device", "gpu7"], "--device gpu7: ", "expected cpu, cuda or cuda:N"),
])


def test_train_options_are_refused_naming_the_option(capfd, tmp_path, args, starts, says):
    message = refused(capfd, "train", "--data", tmp_path / "nowhere", "--out", tmp_path / "run", *args)
    assert message.startswith(starts) and says in message, message
    assert not (tmp_path / "run").exists()


@pytest.mark.torch
def test_train_spec_errors_name_the_file_or_the_override(capfd, tmp_path, write_spec):
    (tmp_path / "out" / "renders").mkdir(parents=True)  # where the spec's data would be
    spec = write_spec()
    run = tmp_path / "run"
    message = refused(capfd, "train", spec, "--out", run, "--set", "train.epochs=0")
    assert message.startswith("--set train.epochs=0: ") and "got 0" in message
    message = refused(capfd, "train", spec, "--out", run, "--set", "epochs=3")  # a train key outside train:
    assert message.startswith("--set epochs=3: unknown key") and "--set train.epochs=3" in message
    message = refused(capfd, "train", spec, "--out", run, "--epochs", "0")
    assert message.startswith("--epochs: ") and "got 0" in message
    message = refused(capfd, "train", spec, "--out", run, "--data", tmp_path / "out" / "renders")
    assert message.startswith("--data: not used with a spec file")
    bad = write_spec("bad.yaml", **{"train.epochs": 0})
    message = refused(capfd, "train", bad, "--out", run)
    assert message.startswith(f"{bad}: train.epochs: ") and "got 0" in message
    message = refused(capfd, "train", bad, "--out", run, "--set", "train.epochs=2", "--set", "train.lr=-1")
    assert message.startswith("--set train.lr=-1: ")  # the file's value was overridden; the override is wrong
    missing = write_spec("missing.yaml", **{"output.dir": str(tmp_path / "elsewhere")})
    message = refused(capfd, "train", missing, "--out", run)
    assert message.startswith(f"{missing}: train.data: ") and "pvnet-data render" in message
    assert not run.exists()


def test_an_unknown_train_key_sends_the_reader_to_docs_training(capfd, tmp_path, write_spec):
    """train: fields are listed in docs/training.md, not in docs/spec.md (which
    the spec's own unknown keys still name)."""
    (tmp_path / "out" / "renders").mkdir(parents=True)
    bad = write_spec("bad.yaml", **{"train.nosuch": 1})
    message = refused(capfd, "train", bad, "--out", tmp_path / "run")
    assert message == (f"{bad}: train.nosuch: unknown key (check its spelling; docs/training.md lists the train "
                       "settings)")
    spec = write_spec()
    message = refused(capfd, "train", spec, "--out", tmp_path / "run", "--set", "train.augment.nosuch=1")
    assert message.startswith("--set train.augment.nosuch=1: unknown key") and "docs/training.md" in message
    message = refused(capfd, "train", spec, "--out", tmp_path / "run", "--set", "nosuch=1")  # a spec key
    assert "docs/spec.md lists the fields" in message and "docs/training.md" not in message
    assert not (tmp_path / "run").exists()


@pytest.mark.torch
def test_a_scenes_only_spec_is_not_sent_to_render_renders(capfd, tmp_path, write_spec):
    spec = write_spec(**{"renders.count": 0, "scenes": {"count": 2, "views": 2}})
    message = refused(capfd, "train", spec, "--out", tmp_path / "run")
    assert message.startswith(f"{spec}: train.data: {tmp_path / 'out' / 'scenes'} does not exist; make it first with "
                              f"`pvnet-data render {spec}`"), message


# ---------------------------------------------------------------------------------------------- model files


@pytest.mark.torch
@pytest.mark.parametrize("kind", ["random bytes", "a text file", "a pickled object"])
def test_a_file_that_is_not_a_model_is_refused_by_evaluate_and_predict(capfd, tmp_path, bad_models, image, kind):
    path = bad_models[kind]
    message = refused(capfd, "evaluate", "--model", path, "--data", tmp_path / "nowhere", "--out", tmp_path / "ev")
    assert message.startswith(f"{path}: not a pvnet-data model file (")
    message = refused(capfd, "predict", "--model", path, image, "--K", "100,100,32,24", "--out", tmp_path / "pred")
    assert message.startswith(f"{path}: not a pvnet-data model file (")
    if kind == "a pickled object":
        assert "pickled" in message and "print" in message
    assert not (tmp_path / "ev").exists() and not (tmp_path / "pred").exists()
    assert "this ran while loading" not in capfd.readouterr().out


@pytest.mark.torch
def test_cuda_on_a_torch_without_it_is_refused_before_anything(capfd, tmp_path, bad_models, image):
    import torch

    if torch.cuda.is_available():
        pytest.skip("a CUDA device is visible here")
    for command, args in (("train", ["--data", tmp_path / "nowhere", "--out", tmp_path / "run"]),
                          ("evaluate", ["--model", bad_models["random bytes"], "--data", tmp_path / "nowhere",
                                        "--out", tmp_path / "ev"]),
                          ("predict", ["--model", bad_models["random bytes"], image, "--K", "100,100,32,24",
                                       "--out", tmp_path / "pred"])):
        message = refused(capfd, command, *args, "--device", "cuda")
        assert message.startswith("--device cuda: no CUDA device (torch ") and message.endswith("use --device cpu")
        assert "built without CUDA" in message or "no GPU visible" in message
        message = refused(capfd, command, *args, "--device", "gpu7")
        assert message.startswith("--device gpu7: expected cpu, cuda or cuda:N")
    assert not any((tmp_path / p).exists() for p in ("run", "ev", "pred"))


# ---------------------------------------------------------------------------------------------- predict inputs


@pytest.mark.torch
def test_predict_checks_every_image_and_the_model_before_writing(capfd, tmp_path, image, monkeypatch):
    monkeypatch.chdir(tmp_path)  # predict's default --out is ./predictions
    K = ["--K", "100,100,32,24"]
    message = refused(capfd, "predict", "--model", tmp_path / "nothere", image, "nonexist.jpg", *K)
    assert message.startswith("nonexist.jpg: cannot read this image") and "no such file" in message
    (tmp_path / "notes.txt").write_text("not an image")
    message = refused(capfd, "predict", "--model", tmp_path / "nothere", "notes.txt", *K)
    assert message.startswith("notes.txt: cannot read this image")
    message = refused(capfd, "predict", "--model", tmp_path / "nothere", image, *K)
    assert message.startswith(f"{tmp_path / 'nothere'}: no such run folder or model file")
    message = refused(capfd, "predict", "--model", tmp_path / "nothere", image, "--K", "0,100,32,24")
    assert message.startswith("--K: expected positive focal lengths")
    assert not (tmp_path / "predictions").exists()


# ---------------------------------------------------------------------------------------------- a trained run


@pytest.fixture(scope="module")
def tiny_run(make_dataset, tmp_path_factory):
    """A finished run of one epoch of one step at 32x32, made as train --help
    shows: a spec file with --set train.X=..."""
    root = make_dataset("train_errors", **{"renders.count": 4})
    run = tmp_path_factory.mktemp("runs") / "run"
    rc = cli.main(["train", str(root.parent / "spec.yaml"), "--out", str(run), "--quiet", "--device", "cpu",
                   "--set", "train.epochs=1", "--set", "train.batch_size=2", "--set", "train.steps_per_epoch=1",
                   "--set", "train.input_size=[32, 32]", "--set", "train.workers=0",
                   "--set", "train.val_pose_samples=0"])
    assert rc == 0
    return run, root


@pytest.mark.torch
def test_the_help_example_trains_with_the_spec_and_its_overrides(tiny_run):
    run, root = tiny_run
    settings = json.loads((run / "settings.json").read_text())
    assert settings["train"]["epochs"] == 1 and settings["train"]["input_size"] == [32, 32]
    assert settings["data"] == [str(root / "renders")]  # the spec's data, composites left out (it makes none)


@pytest.mark.torch
def test_resuming_a_finished_run_says_so_and_touches_nothing(capfd, tiny_run):
    run, _ = tiny_run
    before = tree(run)
    capfd.readouterr()
    assert cli.main(["train", "--resume", str(run)]) == 0
    out, err = capfd.readouterr()
    assert "at epoch 1 of 1" in out and f"pvnet-data train --resume {run} --epochs M" in out and "M > 1" in out
    assert not any(b in out + err for b in BAD)
    message = refused(capfd, "train", "--resume", run, "--epochs", "0")
    assert message.startswith("--epochs: ")
    assert tree(run) == before


@pytest.mark.torch
def test_evaluate_checks_its_data_and_options_before_writing(capfd, tmp_path, tiny_run):
    run, root = tiny_run
    message = refused(capfd, "evaluate", "--model", run, "--data", root / "renders", tmp_path / "nowhere",
                      "--out", tmp_path / "ev")
    assert message.startswith(f"{tmp_path / 'nowhere'}: ")
    message = refused(capfd, "evaluate", "--model", run, "--data", root / "renders", "--out", tmp_path / "ev",
                      "--limit", "0")
    assert message.startswith("--limit: ") and "got 0" in message
    (tmp_path / "afile").write_text("")
    message = refused(capfd, "evaluate", "--model", run, "--data", root / "renders", "--out", tmp_path / "afile")
    assert message.startswith(f"{tmp_path / 'afile'}: --out is a file, not a folder")
    assert not (tmp_path / "ev").exists() and not (run / "eval").exists()


@pytest.mark.torch
def test_train_evaluate_and_predict_never_write_into_an_input_or_a_users_folder(capfd, tmp_path, tiny_run, image):
    run, root = tiny_run
    theirs = tmp_path / "thesis"
    theirs.mkdir()
    (theirs / "thesis.tex").write_text("mine")
    before = tree(root.parent)
    small = ["--epochs", "1", "--steps-per-epoch", "1", "--input-size", "32x32", "--workers", "0", "--device", "cpu"]
    K = ["--K", "100,100,32,24"]
    fake = tmp_path / "myproj"  # a run's file names, not a run's contents
    fake.mkdir()
    (fake / "settings.json").write_text('{"mine": true}')
    (fake / "model.pt").write_bytes(b"my weights")
    cases = [
        (["train", "--data", root / "renders", "--out", root / "run", *small], f"lies inside the input {root}"),
        (["train", "--data", root / "renders", "--out", fake, *small], "did not write (model.pt, settings.json)"),
        (["train", "--data", root / "renders", "--out", run, *small], "holds a run already; pass --resume"),
        (["train", "--data", root / "renders", "--out", theirs, *small], "did not write (thesis.tex)"),
        (["evaluate", "--model", run, "--data", root / "renders", "--out", theirs], "did not write (thesis.tex)"),
        (["evaluate", "--model", run, "--data", root / "renders", "--out", root / "eval"], "lies inside the input"),
        (["predict", "--model", run, image, *K, "--out", theirs], "did not write (thesis.tex)"),
        (["predict", "--model", run, image, *K, "--out", tmp_path], "holds the input"),
    ]
    for args, says in cases:
        assert says in refused(capfd, *args), args
    assert tree(root.parent) == before and [p.name for p in theirs.iterdir()] == ["thesis.tex"]
    assert (fake / "settings.json").read_text() == '{"mine": true}' and (fake / "model.pt").read_bytes() == b"my weights"
    # An evaluation and predictions of ours are replaced with --overwrite only.
    for args in (["evaluate", "--model", run, "--data", root / "renders", "--limit", "1", "--quiet"],
                 ["predict", "--model", run, image, *K]):
        out = tmp_path / args[0]
        assert cli.main([*map(str, args), "--out", str(out)]) == 0
        capfd.readouterr()
        assert "pass --overwrite" in refused(capfd, *args, "--out", out)
        assert cli.main([*map(str, args), "--out", str(out), "--overwrite"]) == 0


# ---------------------------------------------------------------------------------------------- help


def _subcommand(name):
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices[name]


@pytest.mark.parametrize("command", ["train", "evaluate", "predict"])
def test_every_option_states_its_default(command):
    for action in _subcommand(command)._actions:
        if action.dest == "help":
            continue
        text = action.help or ""
        assert "default" in text or "required" in text, (command, action.option_strings or action.dest, text)


def test_the_help_states_the_defaults_the_code_applies():
    from pvnet_data.spec import TrainSpec

    t = TrainSpec()
    helps = {command: {a.dest: " ".join((a.help or "").split()) for a in _subcommand(command)._actions}
             for command in ("train", "evaluate", "predict")}
    train = helps["train"]
    assert f"the spec's train.epochs, else {t.epochs}" in train["epochs"]
    assert f"the spec's train.batch_size, else {t.batch_size}" in train["batch_size"]
    assert t.steps_per_epoch is None and "the whole data set once" in train["steps_per_epoch"]
    assert f"else {t.input_size[1]}x{t.input_size[0]}" in train["input_size"]
    assert f"the spec's train.workers, else {t.workers}" in train["workers"]
    assert "default: 4" in train["prefetch_factor"] and _subcommand("train").get_default("prefetch_factor") == 4
    assert "default: cuda when one is visible, else cpu" in train["device"]
    for command in ("evaluate", "predict"):
        assert "default: uncertainty" in helps[command]["pnp"]
        assert "default: cpu" in helps[command]["device"]
    assert "default: all" in helps["evaluate"]["limit"]
    assert "default: ./predictions" in helps["predict"]["out"]
    assert _subcommand("predict").get_default("out") == "predictions"
    assert re.search(r"train\.epochs=10", train["set"])


@pytest.mark.torch
def test_evaluate_warns_when_the_data_is_what_the_model_was_trained_on(tiny_run, make_dataset, tmp_path, caplog):
    import logging

    from pvnet_data.pvnet.evaluate import evaluate

    run, root = tiny_run
    with caplog.at_level(logging.WARNING):
        evaluate(run, [root / "renders"], tmp_path / "seen", limit=1, progress=False)
    assert f"{root / 'renders'}: the model was trained on this data set" in caplog.text
    caplog.clear()
    held_out = make_dataset("train_errors_held_out", **{"renders.count": 4, "seed": 8})
    with caplog.at_level(logging.WARNING):
        evaluate(run, [held_out / "renders"], tmp_path / "new", limit=1, progress=False)
    assert "trained on this data set" not in caplog.text


@pytest.mark.torch
def test_a_run_stopped_before_its_first_checkpoint_starts_again(capfd, tmp_path, tiny_run):
    import shutil

    run, root = tiny_run
    stopped = tmp_path / "stopped"  # what a run killed in its first epoch leaves
    stopped.mkdir()
    for name in ("settings.json", "environment.json", "metrics.jsonl"):
        shutil.copy(run / name, stopped / name)
    small = ["--epochs", "1", "--steps-per-epoch", "1", "--input-size", "32x32", "--workers", "0", "--device", "cpu",
             "--batch-size", "2", "--quiet"]
    assert cli.main(["train", "--data", str(root / "renders"), "--out", str(stopped), *small]) == 0
    assert (stopped / "checkpoint.pt").is_file() and (stopped / "model.pt").is_file()
    capfd.readouterr()
    assert "holds a run already; pass --resume" in refused(capfd, "train", "--data", root / "renders", "--out",
                                                           stopped, *small)
