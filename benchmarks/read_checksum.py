"""What checking every shard against its checksum costs a reader.

Every reader (``open_dataset``) compares each shard with the sha256 in the
manifest before its first read of it. This measures a full pass over a data set
(every sample decoded, as exports, truncation and a training epoch read it) and
a sparse one (one sample from every shard, as ``preview`` or the first batches
of a shuffled epoch read it), with and without the check, alternating the two in
the same run, fresh readers each time (the files are in the page cache after the
first repetition, as they are for a reader that runs after the writer).

    .venv/bin/python benchmarks/read_checksum.py out/demo --repeat 5
"""

from __future__ import annotations

import argparse
import statistics
import time

from pvnet_data import open_dataset


def full_pass(path, verify: bool) -> float:
    ds = open_dataset(path, verify=verify)
    start = time.perf_counter()
    for i in range(len(ds)):
        ds[i]
    return time.perf_counter() - start


def sparse_pass(path, verify: bool) -> float:
    ds = open_dataset(path, verify=verify)
    start = time.perf_counter()
    for _, first, _ in ds.shards():
        ds[first]
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", help="a data set folder (e.g. out/demo, from pvnet-data render recipes/demo.yaml)")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    ds = open_dataset(args.dataset)
    n, shards = len(ds), len(ds.shards())
    nbytes = sum((ds.root / s.file).stat().st_size for p in ds.parts for s in ds.manifest.parts[p].shards)
    print(f"{args.dataset}: {n} samples in {shards} shards, {nbytes / 2**20:.1f} MiB")
    for name, fn, count in (("full pass", full_pass, n), ("one sample a shard", sparse_pass, shards)):
        times = {True: [], False: []}
        for _ in range(args.repeat):
            for verify in (False, True):
                times[verify].append(fn(args.dataset, verify))
        plain, checked = statistics.median(times[False]), statistics.median(times[True])
        print(f"{name:>20}: {1e3 * plain / count:7.2f} ms a sample unchecked, {1e3 * checked / count:7.2f} checked "
              f"(x{checked / plain:.3f}; medians of {args.repeat})")


if __name__ == "__main__":
    main()
