"""Where each quality function's label views lie: azimuth, elevation and distance per object.

``mvp optimum`` writes each object's label view (``position``) in the object's frame. This script
turns it into the world at the object's canonical pose (``obj_pose`` of ``data/views``), as
spherical coordinates about the object (``pipeline.views``: azimuth from the compartment's
opening, elevation above the horizontal), and prints one row per optima file:

* the objects with a label view, and the median \\|azimuth\\|;
* the median elevation with its quartiles;
* the share of objects within ``--frontal`` degrees of azimuth 0;
* the median distance.

Then, for every further file, the angle between its label view and the first file's, seen from
the object, over the objects both place (median and quartiles). ``--figure`` draws every file's
views in (azimuth, elevation), with the fixed heuristic's view (0°, 45° in the default profile)
marked::

    python scripts/optima_directions.py grasp=data/optima.json tsdf=S/optima.json \\
        [--views data/views] [--frontal 15] [--json OUT.json] [--figure OUT.png]

docs/tsdf_labels.md ("Where the two detectors' optima lie") is this script's table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.errors import MvpError  # noqa: E402

HEURISTIC_DEG = (0.0, 45.0)  # the heuristic relook's (azimuth, elevation) in the default profile


def canonical_poses(views: Path, object_ids: list[str]) -> dict[str, np.ndarray]:
    """object id -> (7,) canonical world pose, from the views store's group attributes."""
    import zarr

    try:
        root = zarr.open_group(str(views), mode="r")
    except (FileNotFoundError, zarr.errors.GroupNotFoundError):
        raise MvpError(
            f"{views}: no views store here; run `dvc repro render` or pass --views"
        ) from None
    have = set(root.group_keys())
    missing = sorted(set(object_ids) - have)
    if missing:
        raise MvpError(
            f"{views} has no views of {len(missing)} object(s) the optima name "
            f"({', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''}); give the views "
            "store the optima were made from"
        )
    return {k: np.asarray(root[k].attrs["obj_pose"], dtype=np.float64) for k in object_ids}


def world_offsets(optima: dict[str, Any], poses: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """object id -> (3,) label view offset from the object, world frame, for the objects with
    a position (a ``failed`` optimum has none)."""
    from pipeline.geometry import quat_to_matrix

    out = {}
    for k, rec in optima.items():
        if rec.get("position") is None:
            continue
        out[k] = quat_to_matrix(poses[k][3:]) @ np.asarray(rec["position"], dtype=np.float64)
    return out


def directions(offsets: dict[str, np.ndarray], frontal_deg: float) -> dict[str, Any]:
    """The summary row of one optima file's world offsets."""
    from pipeline.views import offset_to_spherical

    if not offsets:
        raise MvpError("no object has a label view (every optimum failed)")
    az, el, dist = offset_to_spherical(np.array(list(offsets.values())))
    az, el = np.degrees(az), np.degrees(el)
    return {
        "objects": len(offsets),
        "abs_azimuth_deg_median": float(np.median(np.abs(az))),
        "elevation_deg_median": float(np.median(el)),
        "elevation_deg_quartiles": [float(q) for q in np.percentile(el, [25, 75])],
        "frontal_share": float(np.mean(np.abs(az) <= frontal_deg)),
        "distance_m_median": float(np.median(dist)),
        "azimuth_deg": [float(v) for v in az],
        "elevation_deg": [float(v) for v in el],
    }


def angles_between(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> np.ndarray:
    """(n,) degrees between the two files' views of each object both place."""
    both = sorted(set(a) & set(b))
    u = np.array([a[k] / np.linalg.norm(a[k]) for k in both]).reshape(-1, 3)
    v = np.array([b[k] / np.linalg.norm(b[k]) for k in both]).reshape(-1, 3)
    return np.degrees(np.arccos(np.clip(np.sum(u * v, axis=1), -1.0, 1.0)))


def markdown(rows: dict[str, dict], apart: dict[str, np.ndarray], frontal_deg: float) -> str:
    head = (
        "| optima | objects | median \\|azimuth\\| | median elevation [p25, p75] "
        f"| \\|azimuth\\| <= {frontal_deg:g}° | median distance |\n|---|---|---|---|---|---|\n"
    )
    body = "".join(
        f"| {name} | {r['objects']} | {r['abs_azimuth_deg_median']:.0f}° "
        f"| {r['elevation_deg_median']:.0f}° [{r['elevation_deg_quartiles'][0]:.0f}°, "
        f"{r['elevation_deg_quartiles'][1]:.0f}°] | {100 * r['frontal_share']:.0f} % "
        f"| {r['distance_m_median']:.2f} m |\n"
        for name, r in rows.items()
    )
    first = next(iter(rows))
    tail = "".join(
        f"\n{name} against {first}: a median {np.median(d):.0f}° apart (quartiles "
        f"{np.percentile(d, 25):.0f}° and {np.percentile(d, 75):.0f}°) over {len(d)} objects\n"
        for name, d in apart.items()
    )
    return head + body + tail


def figure(rows: dict[str, dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, r in rows.items():
        ax.scatter(r["azimuth_deg"], r["elevation_deg"], s=18, alpha=0.7, label=name)
    ax.scatter(*HEURISTIC_DEG, marker="*", s=220, c="k", label="heuristic (0°, 45°)")
    ax.set_xlabel("azimuth (deg, 0 = out of the compartment's opening)")
    ax.set_ylabel("elevation (deg)")
    ax.set_title("Label views per object, world frame at the canonical pose")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("optima", nargs="+", help="NAME=OPTIMA.json (mvp optimum's output)")
    ap.add_argument("--views", type=Path, default=Path("data/views"), help="the views store")
    ap.add_argument("--frontal", type=float, default=15.0, help="|azimuth| counted as frontal")
    ap.add_argument("--json", type=Path, help="write the rows (and angles) here")
    ap.add_argument("--figure", type=Path, help="azimuth-elevation scatter (PNG)")
    args = ap.parse_args(argv)
    files = []
    for item in args.optima:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            sys.exit(f"{item!r}: give NAME=OPTIMA.json, e.g. grasp=data/optima.json")
        files.append((name, Path(path)))
    offsets: dict[str, dict[str, np.ndarray]] = {}
    rows: dict[str, dict] = {}
    try:
        for name, path in files:
            try:
                optima = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise MvpError(f"{path}: {e}") from None
            poses = canonical_poses(args.views, sorted(optima))
            offsets[name] = world_offsets(optima, poses)
            rows[name] = directions(offsets[name], args.frontal)
    except MvpError as e:
        sys.exit(str(e))
    first = files[0][0]
    apart = {n: angles_between(offsets[first], offsets[n]) for n, _ in files[1:]}
    print(markdown(rows, apart, args.frontal), end="")
    if args.json:
        out = {"rows": rows, "apart_deg": {n: [float(v) for v in d] for n, d in apart.items()}}
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    if args.figure:
        figure(rows, args.figure)


if __name__ == "__main__":
    main()
