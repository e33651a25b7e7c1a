"""Reading a samples split with a Zarr chunk per sample against one chunk per shard.

``chunk_per_sample_over_shard``: the time to read every array of a split whole (as the training
stage's cache and references do) from a copy written with ``samples.chunk_size: 1`` (the layout
before session 23) ÷ from a copy with whole-shard chunks (the default), the same arrays, codecs
and shards, in one process, interleaved rounds.  The arrays come from an existing samples store
(default ``data/samples.zarr``, made by ``dvc repro samples``); the copies go to a temporary
folder.  Prints one JSON line::

    python benchmarks/store_read.py
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr

from pipeline import bench

ROUNDS = 3


def write_copy(src: zarr.Group, out: Path, chunk: int | None) -> None:
    """``src``'s arrays into a new group at ``out``: its shards, chunks of ``chunk`` samples
    (None: the whole shard)."""
    g = zarr.open_group(str(out), mode="w", zarr_format=3)
    for name in src.array_keys():
        a = src[name]
        tail = a.shape[1:]
        shard = a.shards[0] if a.shards else a.chunks[0]
        z = g.create_array(
            name,
            shape=a.shape,
            dtype=a.dtype,
            chunks=(chunk or shard, *tail),
            shards=(shard, *tail),
            compressors=a.compressors,
            fill_value=0,
        )
        z[...] = a[:]


def read_all(path: Path) -> float:
    t = time.perf_counter()
    g = zarr.open_group(str(path), mode="r")
    for name in g.array_keys():
        np.asarray(g[name][:])
    return time.perf_counter() - t


def main() -> None:
    ap = bench.parser(__doc__, sets=False)
    ap.add_argument("--store", type=Path, default=Path("data/samples.zarr"))
    ap.add_argument("--split", default="train")
    args = ap.parse_args()
    if not (args.store / args.split).is_dir():
        raise SystemExit(f"{args.store}/{args.split}: no such split; run `dvc repro samples`")
    src = zarr.open_group(str(args.store), mode="r")[args.split]
    with tempfile.TemporaryDirectory() as tmp:
        per_sample, whole = Path(tmp) / "per_sample.zarr", Path(tmp) / "whole.zarr"
        write_copy(src, per_sample, 1)
        write_copy(src, whole, None)
        a, b = zarr.open_group(str(per_sample), mode="r"), zarr.open_group(str(whole), mode="r")
        for name in src.array_keys():
            assert np.array_equal(a[name][:], b[name][:])
        slow, fast = [], []
        for _ in range(ROUNDS):
            slow.append(read_all(per_sample))
            fast.append(read_all(whole))
    s, f = statistics.median(slow), statistics.median(fast)
    bench.emit(
        {
            "samples": int(src["mask"].shape[0]),
            "arrays": len(list(src.array_keys())),
            "chunk_per_sample_s": round(s, 2),
            "chunk_per_shard_s": round(f, 2),
            "chunk_per_sample_over_shard": round(s / f, 1),
        }
    )


if __name__ == "__main__":
    main()
