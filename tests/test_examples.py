"""Every example a user is shown runs: the commands in the README's blocks, as
printed, and every ``e.g.`` of every command's ``--help``; the README's synopsis
names only options the commands have."""

from __future__ import annotations

import argparse
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO

PVNET_DATA = str(Path(sys.executable).parent / "pvnet-data")
README = (REPO / "README.md").read_text()


def _blocks(text: str) -> list[tuple[str, str]]:
    """``(language, body)`` of every fenced block."""
    return re.findall(r"```(\w*)\n(.*?)```", text, flags=re.S)


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    from pvnet_data_app import cli

    parser = cli.build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def _readme_commands() -> list[str]:
    """The README's runnable ``pvnet-data`` commands, as printed (comments off)."""
    out = []
    for lang, body in _blocks(README):
        for line in body.splitlines():
            line = line.split("  #")[0].strip()
            if ".venv/bin/pvnet-data " in line:
                out.append(line[line.index(".venv/bin/pvnet-data "):])
    return out


def test_the_readme_synopsis_names_real_options():
    subs = _subparsers()
    synopsis = next(body for _, body in _blocks(README) if body.startswith("pvnet-data render SPEC"))
    for line in synopsis.splitlines():
        words = line.split()
        assert words[0] == "pvnet-data" and words[1] in subs, line
        sub = subs[words[1]]
        known = {s: a for a in sub._actions for s in a.option_strings}
        for opt, value in re.findall(r"(--[a-z-]+)(?:[ =]([a-z0-9|.-]+))?", line):
            assert opt in known, f"README: `{line}` names {opt}, which `pvnet-data {words[1]}` does not have"
            choices = known[opt].choices
            if choices and value and "|" in value:
                assert set(value.split("|")) <= set(choices), f"README: {opt} {value} but the choices are {choices}"


@pytest.mark.gl
@pytest.mark.slow
def test_the_readme_commands_run_as_printed(tmp_path):
    """The quick start's render of the embedded demo recipe, then what the README
    says to look at, then its Python block: in a fresh folder, as a newcomer types
    them (``recipes/`` is the repository's; ``out/`` lands in the folder)."""
    (tmp_path / "recipes").symlink_to(REPO / "recipes")
    commands = _readme_commands()
    assert [c.split()[1] for c in commands] == ["render", "inspect", "preview"], commands
    for command in commands:
        args = shlex.split(command)[1:]
        run = subprocess.run([PVNET_DATA, *args], cwd=tmp_path, capture_output=True, text=True, timeout=900)
        assert run.returncode == 0, f"{command}\n{run.stdout}\n{run.stderr}"
        assert "Traceback" not in run.stderr and "WARN" not in run.stderr, run.stderr
    assert (tmp_path / "grid.png").is_file()
    python = next(body for lang, body in _blocks(README) if lang == "python")
    run = subprocess.run([sys.executable, "-c", python], cwd=tmp_path, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


#: How each example of a ``--help`` (an ``e.g.``, a ``--set key=value``) is run:
#: (command, example) -> (arguments, marks), where ``{spec}`` is a tiny spec file,
#: ``{data}`` the data set (renders and composites) rendered from it, ``{repo}``
#: the repository and ``{tmp}`` the test's folder; None: not runnable here (said
#: why). A new example fails the test until it is added here.
SMALL_TRAIN = ["--set", "train.steps_per_epoch=1", "--set", "train.batch_size=2", "--set", "train.input_size=[32, 32]",
               "--set", "train.workers=0", "--set", "train.val_pose_samples=0", "--device", "cpu", "--quiet"]
TORCH = [pytest.mark.torch]
HELP_EXAMPLES = {
    ("render", "recipes/demo.yaml"): (["render", "{repo}/recipes/demo.yaml", "--set", "renders.count=2",
                                       "--set", "composites.count=1", "--set", "output.dir={tmp}/demo",
                                       "--workers", "1", "--quiet"], []),
    ("render", "--set renders.count=100"): (["render", "{spec}", "--set", "renders.count=100", "--set",
                                             "output.dir={tmp}/hundred", "--workers", "1", "--quiet"], []),
    ("render", "auto, or HOST:6379"): None,  # a Ray cluster's address: tests/generation/test_ray.py starts a local one
    ("train", "recipes/demo.yaml"): (["train", "{spec}", "--out", "{tmp}/run", "--set", "output.dir={data}",
                                      "--set", "train.epochs=1", *SMALL_TRAIN], TORCH),
    ("train", "out/duck/renders out/duck/composites"): (["train", "--data", "{data}/renders", "{data}/composites",
                                                         "--out", "{tmp}/run", "--epochs", "1", *SMALL_TRAIN],
                                                        TORCH),
    ("train", "--set train.epochs=10"): (["train", "{spec}", "--out", "{tmp}/run", "--set", "output.dir={data}",
                                          "--set", "train.epochs=10", *SMALL_TRAIN], TORCH),
    ("train", "--set output.dir=out/try"): (["train", "{spec}", "--out", "{tmp}/run", "--set", "output.dir={data}",
                                             "--set", "train.epochs=1", *SMALL_TRAIN], TORCH),
    ("train", "--set train.lr=0.01"): (["train", "--data", "{data}/renders", "--out", "{tmp}/run", "--set",
                                        "train.lr=0.01", "--epochs", "1", *SMALL_TRAIN], TORCH),
    ("train", "--set lr=0.01"): (["train", "--data", "{data}/renders", "--out", "{tmp}/run", "--set", "lr=0.01",
                                  "--epochs", "1", *SMALL_TRAIN], TORCH),
    ("train", "--set train.val_fraction=F"): None,  # F stands for a fraction; test_trainer holds data out
}


def _help_examples() -> list[tuple[str, str]]:
    found = []
    for name, sub in _subparsers().items():
        texts = [sub.description or ""] + [a.help or "" for a in sub._actions]
        for text in texts:
            text = " ".join(text.split())
            for m in re.finditer(r"e\.g\. ([^;)]*?)(?: \(|;|\)|$)", text):
                found.append((name, m.group(1).strip()))
            for m in re.finditer(r"--set [\w.]+=[^\s,;)]+", text):
                found.append((name, m.group(0)))
    return sorted(set(found))


def test_every_help_example_is_known():
    unknown = [e for e in _help_examples() if e not in HELP_EXAMPLES]
    assert not unknown, f"add these --help examples to HELP_EXAMPLES, with how to run them: {unknown}"


@pytest.mark.gl
@pytest.mark.parametrize("example", [pytest.param(e, marks=how[1], id=f"{e[0]}:{e[1]}")
                                     for e, how in HELP_EXAMPLES.items() if how is not None])
def test_every_help_example_runs(example, make_dataset, tmp_path):
    data = make_dataset("help-examples", **{"renders.count": 4, "composites": {"count": 2, "instances": [1, 2]}})
    args = [a.format(spec=data.parent / "spec.yaml", data=data, tmp=tmp_path, repo=REPO)
            for a in HELP_EXAMPLES[example][0]]
    run = subprocess.run([PVNET_DATA, *args], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, f"{example}: {args}\n{run.stdout}\n{run.stderr}"
    assert "Traceback" not in run.stderr


def _shown(default) -> list[str]:
    """How a help text may write an option's default value."""
    if isinstance(default, (tuple, list)):
        parts = [f"{v:g}" if isinstance(v, float) else str(v) for v in default]
        return [" ".join(parts), "x".join(parts)]
    return [f"{default:g}" if isinstance(default, float) else str(default)]


@pytest.mark.parametrize("command", sorted(_subparsers()))
def test_every_option_states_its_default(command):
    for action in _subparsers()[command]._actions:
        if action.dest == "help" or (not action.option_strings and action.nargs != "?"):
            continue  # a positional argument is required, and usage says so
        text = " ".join((action.help or "").split())
        where = (command, action.option_strings or action.dest, text)
        assert "default" in text or "required" in text, where
        if action.default not in (None, False, argparse.SUPPRESS) and not action.required:
            assert any(s in text for s in _shown(action.default)), where
