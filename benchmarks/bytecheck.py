"""The byte check, run by hand: does a change leave every output byte as it was?

It makes one set of outputs with the code of an installed pvnet-data (renders,
composites from fresh renders, from an instance pool and cut from a data set,
truncated crops, BOP, clean-pvnet and LINEMOD exports, a BOP import) and lists
the sha256 of every file; two listings made on the same machine with the same
releases (before and after a change) must be equal. It is not in the test
suite: pixels differ across CPUs and releases (docs/reliability.md), so a
listing compares only with one made beside it.

    # the change, with this checkout's venv
    .venv/bin/python benchmarks/bytecheck.py make /tmp/after
    # the code before it, in a worktree with a venv of its own
    git worktree add /tmp/base main && python3 -m venv /tmp/base/.venv
    /tmp/base/.venv/bin/pip install -c .ci/constraints.txt -e '/tmp/base[render]'
    /tmp/base/.venv/bin/pip install --no-deps pyrender==0.1.45
    .venv/bin/python benchmarks/bytecheck.py make /tmp/before --python /tmp/base/.venv/bin/python
    .venv/bin/python benchmarks/bytecheck.py compare /tmp/before /tmp/after
    # a change that records more in the samples' params: images and labels equal
    .venv/bin/python benchmarks/bytecheck.py compare /tmp/before /tmp/after --except-params

Manifests are compared by what decides the samples (spec hash, parts, shards'
checksums, objects), not by their paths or the recorded environment.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "recipes" / "demo.yaml"
SCENES = REPO / "recipes" / "scenes.yaml"
SMALL = ["--set", "renders.count=24", "--set", "composites.count=12", "--set", "output.shard_size=8"]
#: Physically placed scenes (pyrender) and the same scenes and renders by Cycles,
#: small: 3 scenes x 3 views at 160 x 120 (K scaled to fit).
SMALL_SCENES = ["--set", "scenes.count=3", "--set", "scenes.views=3", "--set", "camera.width=160", "--set",
                "camera.height=120", "--set", "camera.K=[[143.1, 0, 81.3], [0, 143.4, 60.5], [0, 0, 1]]",
                "--set", "output.shard_size=4"]
SMALL_CYCLES = ["--set", "renders.renderer=cycles", "--set", "cycles.samples=4", "--set", "renders.count=4"]


def _steps(work: Path) -> list[list[str]]:
    """The commands of the set, in order (paths under ``work``)."""
    main, pool, cut = work / "ds", work / "ds_pool", work / "ds_cut"
    return [
        ["render", str(DEMO), *SMALL, "--set", f"output.dir={main}", "--workers", "2"],
        ["render", str(DEMO), *SMALL, "--set", "composites.pool={uses: 4, block: 8}", "--set",
         f"output.dir={pool}", "--workers", "2"],
        ["render", str(DEMO), *SMALL, "--set", "renders.count=0", "--set", f"composites.source={main / 'renders'}",
         "--set", f"output.dir={cut}", "--workers", "1"],
        ["truncate", str(main), "--out", str(work / "truncated"), "--size", "128x128", "--shard-size", "16"],
        ["export", str(main), "--format", "bop", "--out", str(work / "bop")],
        ["export", str(main), "--format", "clean-pvnet", "--out", str(work / "custom")],
        ["export", str(main / "renders"), "--format", "linemod", "--class", "duck", "--out", str(work / "linemod")],
        ["import", "bop", str(work / "bop"), "--split", "train", "--out", str(work / "imported"), "--workers", "1"],
        ["render", str(SCENES), *SMALL_SCENES, "--set", f"output.dir={work / 'scenes'}", "--workers", "2"],
        ["render", str(SCENES), *SMALL_SCENES, *SMALL_CYCLES, "--set", f"output.dir={work / 'scenes_cycles'}",
         "--workers", "2"],
        ["export", str(work / "scenes"), "--format", "bop", "--out", str(work / "scenes_bop")],
    ]


#: Facts a part's plan records in the manifest that follow from the spec and
#: decide no sample (``exact_masks``: whether its masks are the renderer's own
#: silhouettes, which truncation reads); left out, so that a listing made before
#: a part recorded one compares with one made after.
RECORDED_FACTS = ("exact_masks",)


def _digest(path: Path) -> str:
    if path.name == "dataset.json":  # what decides the samples, not where they were written or by what
        m = json.loads(path.read_text())
        decisive = {k: m.get(k) for k in ("spec_hash", "parts", "objects")}
        for part in (decisive["parts"] or {}).values():
            for key in RECORDED_FACTS:
                part.pop(key, None)
        return hashlib.sha256(json.dumps(decisive, sort_keys=True).encode()).hexdigest()
    return hashlib.sha256(path.read_bytes()).hexdigest()


#: Where the set is made, whatever OUT is: the cut composites' spec names their
#: source's path, which goes into their spec hash and so into their shards' bytes.
WORK = Path(tempfile.gettempdir()) / "pvnet-data-bytecheck"


def make(out: Path, python: str) -> None:
    """Make the set in WORK, one make at a time on a machine (a lock beside WORK)."""
    import fcntl

    with open(f"{WORK}.lock", "w") as lock:
        print(f"waiting for {WORK}.lock ...", flush=True)
        fcntl.flock(lock, fcntl.LOCK_EX)
        if WORK.exists():  # left by a make that was killed: the lock is ours, so nobody else's
            shutil.rmtree(WORK)
        _make(out, python)


def _make(out: Path, python: str) -> None:
    if (out / "listing.json").exists():
        raise SystemExit(f"{out / 'listing.json'} exists: give a new OUT")
    work = WORK
    work.mkdir(parents=True)
    for step in _steps(work):
        print("pvnet-data", " ".join(step[:2]), "...", flush=True)
        # From the work folder: `python -m` puts the working folder first on sys.path, and a checkout's own
        # pvnet_data/ there would be imported instead of the one installed in `python`'s venv.
        run = subprocess.run([python, "-m", "pvnet_data_app.cli", *step, "--quiet"], capture_output=True, text=True,
                             cwd=work)
        if run.returncode != 0:
            raise SystemExit(f"{' '.join(step)} failed:\n{run.stderr}")
    listing = _listing(work)
    out.mkdir(parents=True, exist_ok=True)
    shutil.move(str(work), str(out / "work"))
    (out / "listing.json").write_text(json.dumps(listing, indent=1) + "\n")
    version = subprocess.run([python, "-c", "import pvnet_data; print(pvnet_data.__file__)"], capture_output=True,
                             text=True, cwd=out).stdout.strip()
    print(f"wrote {out / 'listing.json'}: {len(listing)} files, made by {version}")


def _listing(work: Path) -> dict:
    return {p.relative_to(work).as_posix(): _digest(p) for p in sorted(work.rglob("*")) if p.is_file()}


def relist(out: Path) -> None:
    """List a made set again (``OUT/work``), by this script's rules."""
    listing = _listing(out / "work")
    (out / "listing.json").write_text(json.dumps(listing, indent=1) + "\n")
    print(f"wrote {out / 'listing.json'}: {len(listing)} files")


def _h5_items(path: Path) -> dict:
    """A shard's every dataset (its bytes, or its objects' for variable-length
    ones) and attribute, by name, but ``params``."""
    import h5py
    import numpy as np

    items = {}
    with h5py.File(path, "r") as f:
        items.update({f"@{k}": repr(v) for k, v in f.attrs.items()})

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and name != "params":
                data = obj[()]
                items[name] = (data.tobytes() if data.dtype != object else
                               b"".join(np.asarray(v).tobytes() for v in data.ravel()), data.shape, str(data.dtype))
        f.visititems(visit)
    return items


def _params(path: Path) -> list:
    import h5py

    with h5py.File(path, "r") as f:
        return [json.loads(v) for v in f["params"][()]] if "params" in f else []


def _params_diff(a, b, at: str = "") -> tuple[set, set]:
    """Where params ``b`` add to ``a`` (keys new in a dict, anywhere) and where
    they differ otherwise (a value changed, a key removed, lists of other lengths)."""
    if isinstance(a, dict) and isinstance(b, dict):
        added, changed = {f"{at}.{k}".lstrip(".") for k in b.keys() - a.keys()}, {
            f"{at}.{k}".lstrip(".") for k in a.keys() - b.keys()}
        for k in a.keys() & b.keys():
            more, other = _params_diff(a[k], b[k], f"{at}.{k}")
            added |= more
            changed |= other
        return added, changed
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        added, changed = set(), set()
        for x, y in zip(a, b):
            more, other = _params_diff(x, y, f"{at}[]")
            added |= more
            changed |= other
        return added, changed
    return set(), (set() if a == b else {at})


def _same_but_params(a: Path, b: Path) -> str | None:
    """Why two changed files of the same name are the same but for the
    samples' params, or None when more differs: shards (.h5) whose every
    dataset but ``params`` (images, depth, masks, instances, K...) and every
    attribute are equal; manifests equal but for their shards' sha256."""
    if a.suffix == ".h5":
        pa, pb = _params(a), _params(b)
        if _h5_items(a) != _h5_items(b) or len(pa) != len(pb):
            return None
        added, changed = _params_diff(pa, pb)
        if changed:  # a value recorded before differs: the samples were drawn otherwise
            return None
        return f"params only, every value recorded before the same; added: {', '.join(sorted(added))}"
    if a.name == "dataset.json":
        def without_sums(p):
            m = json.loads(p.read_text())
            parts = m.get("parts") or {}
            for part in parts.values():
                for key in RECORDED_FACTS:
                    part.pop(key, None)
                for shard in part.get("shards", []):
                    shard.pop("sha256", None)
            return {k: m.get(k) for k in ("spec_hash", "objects")}, parts
        return "the shards' sha256 only" if without_sums(a) == without_sums(b) else None
    return None


def compare(a: Path, b: Path, except_params: bool = False) -> int:
    """Compare two listings; ``except_params``: a changed shard or manifest
    whose images, depths, masks and labels are the same (only the samples'
    params differ) is listed as such and does not fail the check."""
    la, lb = (json.loads((p / "listing.json").read_text()) for p in (a, b))
    changed = sorted(k for k in la.keys() & lb.keys() if la[k] != lb[k])
    only_a, only_b = sorted(la.keys() - lb.keys()), sorted(lb.keys() - la.keys())
    params_only = {}
    if except_params:
        for k in changed:
            why = _same_but_params(a / "work" / k, b / "work" / k)
            if why is not None:
                params_only[k] = why
        changed = [k for k in changed if k not in params_only]
    same = len(la.keys() & lb.keys()) - len(changed) - len(params_only)
    print(f"{same} files the same, {len(changed)} changed, {len(only_a)} only in {a}, {len(only_b)} only in {b}"
          + (f", {len(params_only)} the same but for the samples' params" if except_params else ""))
    for name, why in params_only.items():
        print(f"  same but params: {name}: {why}")
    for title, names in (("changed", changed), (f"only in {a}", only_a), (f"only in {b}", only_b)):
        for name in names[:20]:
            print(f"  {title}: {name}")
    return 1 if changed or only_a or only_b else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    mk = sub.add_parser("make", help="make the set with an installed pvnet-data and list its files' sha256")
    mk.add_argument("out", type=Path)
    mk.add_argument("--python", default=sys.executable,
                    help="the Python of the venv whose pvnet-data makes the set (default: this one)")
    rl = sub.add_parser("relist", help="list a made set (OUT/work) again, by this script's rules")
    rl.add_argument("out", type=Path)
    cmp = sub.add_parser("compare", help="compare two listings; exit 1 when they differ")
    cmp.add_argument("a", type=Path)
    cmp.add_argument("b", type=Path)
    cmp.add_argument("--except-params", action="store_true",
                     help="a shard whose datasets but params (images, depths, masks, labels) are equal, and a "
                          "manifest equal but for its shards' sha256, pass: for a change that records more params")
    args = ap.parse_args()
    if args.command == "make":
        make(args.out, args.python)
        return 0
    if args.command == "relist":
        relist(args.out)
        return 0
    return compare(args.a, args.b, args.except_params)


if __name__ == "__main__":
    sys.exit(main())
