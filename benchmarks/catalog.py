"""The catalog's resting-pose search against the exhaustive search it replaced, one process.

* ``rest_exhaustive_over_pruned``: :func:`pipeline.sim.catalog.stable_rest_exhaustive` (a
  support-polygon hull for every facet plane) ÷ :func:`pipeline.sim.catalog.stable_rest` (planes
  tallest first, bounded, stopping early), over the default catalog's hulls, the same answer
  for every hull (asserted), interleaved rounds;
* ``catalog_s``: building the default catalog from its meshes (what every stage process that
  needs it, and each of the samples stage's workers, pays once).

Prints one JSON line::

    python benchmarks/catalog.py
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from pipeline import bench
from pipeline.sim import catalog

ROUNDS = 5


def main() -> None:
    bench.parser(__doc__, sets=False).parse_args()  # --help; no options
    params = bench.load_bench_params()
    t = time.perf_counter()
    objects = catalog.build_catalog(params.objects)
    build_s = time.perf_counter() - t
    hulls = [(o.hull_vertices, o.hull_faces) for o in objects]
    for v, f in hulls:
        a, b = catalog.stable_rest(v, f), catalog.stable_rest_exhaustive(v, f)
        assert np.array_equal(a[0], b[0]) and a[1] == b[1]
    base, ours = [], []
    for _ in range(ROUNDS):
        t = time.perf_counter()
        for v, f in hulls:
            catalog.stable_rest_exhaustive(v, f)
        base.append(time.perf_counter() - t)
        t = time.perf_counter()
        for v, f in hulls:
            catalog.stable_rest(v, f)
        ours.append(time.perf_counter() - t)
    b, o = statistics.median(base), statistics.median(ours)
    bench.emit(
        {
            "hulls": len(hulls),
            "rest_pruned_ms": round(o / len(hulls) * 1e3, 2),
            "rest_exhaustive_ms": round(b / len(hulls) * 1e3, 2),
            "catalog_s": round(build_s, 2),
            "rest_exhaustive_over_pruned": round(b / o, 2),
        }
    )


if __name__ == "__main__":
    main()
