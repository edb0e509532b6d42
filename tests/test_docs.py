"""What the documents say about the code and each other, read from the
documents, so that the two cannot drift apart: docs/format.md's list of the
options that count as absent at their defaults is the spec hash's own
(LATER_OPTIONS), the scenes recipe's time is one figure wherever it is given,
and docs/benchmarks.md has a section for every benchmark script."""

from __future__ import annotations

import re

from conftest import REPO

from pvnet_data.spec.hashing import LATER_OPTIONS


def _later_options_in(text: str) -> list[str]:
    """The names in backticks of format.md's sentence 'options added later, ...,
    count as absent at their defaults'."""
    m = re.search(r"options added later, (.*?), count as absent", text, re.S)
    assert m, "docs/format.md: no sentence 'options added later, ..., count as absent at their defaults'"
    return re.findall(r"`([^`]+)`", m.group(1))


def test_format_md_lists_the_later_options_of_the_spec_hash():
    listed = _later_options_in((REPO / "docs" / "format.md").read_text())
    expected = [f"{section}.{key}" if section else key for section, key, _ in LATER_OPTIONS]
    assert len(listed) == len(set(listed)), f"docs/format.md names a later option twice: {listed}"
    assert sorted(listed) == sorted(expected), (
        f"docs/format.md's later options differ from pvnet_data/spec/hashing.py's LATER_OPTIONS: "
        f"missing {sorted(set(expected) - set(listed))}, not there {sorted(set(listed) - set(expected))}")


def test_the_later_options_are_read_from_the_sentence():
    text = "the hash (options added later, `a.b`, `c` and `d.e`, count as absent at their defaults)"
    assert _later_options_in(text) == ["a.b", "c", "d.e"]


def test_the_scenes_recipe_time_is_one_figure():
    """README, docs/spec.md and the recipe's own comment give the same time for
    recipes/scenes.yaml's 100 views."""
    figures = {}
    for name in ("README.md", "docs/spec.md", "recipes/scenes.yaml"):
        text = " ".join((REPO / name).read_text().replace("#", " ").split())
        found = re.findall(r"100 views,? in (\d+(?:\.\d+)?) s\b", text)
        assert len(found) == 1, f"{name}: expected one '100 views in N s', found {found}"
        figures[name] = found[0]
    assert len(set(figures.values())) == 1, f"the scenes recipe's time differs: {figures}"


def test_benchmarks_md_has_a_section_for_every_benchmark():
    text = (REPO / "docs" / "benchmarks.md").read_text()
    headings = re.findall(r"^## .*$", text, re.M)
    scripts = sorted(p.name for p in (REPO / "benchmarks").iterdir()
                     if p.suffix in (".py", ".sh") and not p.name.startswith("_"))
    missing = [s for s in scripts if not any(f"`benchmarks/{s}`" in h or f"`{s}`" in h for h in headings)]
    assert not missing, f"docs/benchmarks.md has no section (a '## ...' heading naming it) for {missing}"


def test_the_files_the_documents_name_exist():
    """Every file of the repository's code that README.md or docs/*.md names by
    its path (pvnet_data/, renderers/, tests/, benchmarks/, .ci/) is there: a
    module moved or split leaves no stale name behind."""
    pages = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    missing = []
    for page in pages:
        for path in re.findall(r"(?<![\w/.])((?:pvnet_data|renderers|tests|benchmarks|\.ci)/[\w./-]*\w)",
                               page.read_text()):
            if not (REPO / path).exists():
                missing.append(f"{page.relative_to(REPO)}: {path}")
    assert not missing, "the documents name files that are not there:\n" + "\n".join(sorted(set(missing)))
