"""Where the relooks gain: at the wall poses and elsewhere (docs/results.md, "The wall poses").

A wall pose is a trial whose object pose carries its canonical optimum, by Eq. 1, out of the
admissible region (the angular and distance ranges, or a wall across the sight line):
``pipeline.dataset.samples.at_wall``, the test by which ``samples.label: eq1`` rejects a draw.
So the default store holds no training sample at such a pose, and there the ``label`` relook
looks from the optimum clamped back into the region. This script splits the trials of one or
more ``mvp results`` runs on the same trials into the wall poses and the rest, and prints per
group and split each method's SR-5 gain over ``initial`` (paired, 95 % bootstrap interval), its
share of a reference's gain (``--share``, default ``oracle`` and ``label``) and, with
``--pairs``, paired differences between methods. ``--hybrid`` composes a method of one
method's outcomes at the wall poses and another's elsewhere: a ceiling, since no relook knows
which poses are wall poses without the object's true pose. ``--by-route`` composes one from a
routed checkpoint's run (``mvp route``, docs/wall_policy.md) where its wall network answered and
another method elsewhere, which needs no true pose::

    python scripts/wall_split.py RUN.json[+NEXT.json] ... [--as NAME=RUN.json ...] \\
        [--methods optimized,label,oracle] [--share oracle,label] [--pairs A-B,...] \\
        [--hybrid NAME=WALL:ELSEWHERE ...] [--by-route NAME=ROUTED:ELSEWHERE ...] \\
        [--detector antipodal] [--params params.yaml] \\
        [--optima data/optima.json] [--json OUT.json] [--markdown OUT.md] [--figure OUT.png]

The runs are joined trial by trial (by group and trial index) on the trials every one of them
holds; they must agree on each shared trial's object and ``initial`` outcomes (same params and
seed), and a method is read from the first run that has it. ``--as NAME=RUN.json`` adds that
run's ``optimized`` as method NAME (another network on the same trials). Each trial's object
pose is redrawn from ``--params`` (the runs' params: trials are keyed by index), so runs of any
version split alike; the drawn pose lies within a millimetre of the settled one a run records
in ``per_trial_view``. Where a run has a ``label`` view for every trial, the script also counts
the trials where it left Eq. 1's position: nearly the wall poses, not exactly, since the relook
tests the region around the centre it estimates from the cloud.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from committed_figure import save_png  # noqa: E402
from share_by_trials import join as join_pieces  # noqa: E402

from pipeline.errors import MvpError  # noqa: E402
from pipeline.evaluation.aggregate import finite  # noqa: E402
from pipeline.evaluation.world import GROUPS  # noqa: E402
from pipeline.io import atomic_file, write_json  # noqa: E402
from pipeline.metrics import TOP_N, TrialCounts, paired_bootstrap, paired_share  # noqa: E402

SPLITS = ("all", "wall", "elsewhere")
MOVED_M = 1e-3  # a label view this far from Eq. 1's position was clamped (poses kept to 10 µm)


def _load(spec: str) -> dict:
    """One run, or pieces of one (``A.json+B.json``: a run and its ``--first-trial``
    continuation, joined as ``scripts/share_by_trials.py`` does; of their per_trial_view only
    a routed checkpoint's routes are kept, :func:`join_routes`)."""
    runs = []
    for part in spec.split("+"):
        path = Path(part)
        if not path.exists():
            raise MvpError(f"{path}: no such run; write it with `mvp results --metrics {path}`")
        runs.append(json.loads(path.read_text()))
    if len(runs) == 1:
        return runs[0]
    return {**join_pieces(runs), "per_trial_view": join_routes(runs)}


def join_routes(pieces: Sequence[dict]) -> dict[str, dict[str, list]]:
    """{group: {"trial", "routed"}} of a routed checkpoint's run in pieces, for each group every
    piece recorded its routes for (``per_trial_view.<group>.routed``); {} for other runs."""
    out: dict[str, dict[str, list]] = {}
    for g in GROUPS:
        recs = [p.get("per_trial_view", {}).get(g, {}) for p in pieces]
        if all("routed" in r for r in recs):
            out[g] = {
                "trial": [k for r in recs for k in r["trial"]],
                "routed": [x for r in recs for x in r["routed"]],
            }
    return out


def join_runs(
    runs: Sequence[tuple[str, dict]], aliases: Sequence[tuple[str, str, dict]], det: str, group: str
) -> dict[str, Any]:
    """The trials every run holds for ``group`` under detector ``det``: {"trial": (n,) array,
    "object": [id], "c1"/"c5": {method: [count per trial, None where it did not apply]}}.

    ``runs`` are (name, metrics); ``aliases`` (NAME, file name, metrics) add a run's
    ``optimized`` as method NAME.  MvpError when a run lacks the detector or group, or two runs
    disagree on a shared trial's object or initial outcomes."""
    every = list(runs) + [(name, run) for _, name, run in aliases]
    tables = []
    for name, run in every:
        t = run.get("per_trial", {}).get(det, {}).get(group)
        if t is None:
            raise MvpError(f"{name} has no per_trial counts for {det}/{group}")
        if "initial" not in t["c5"]:
            raise MvpError(f"{name}: no initial outcomes for {det}/{group}; every run needs them")
        tables.append((name, t, {k: i for i, k in enumerate(t["trial"])}))
    for _, name, run in aliases:
        if "optimized" not in run["per_trial"][det][group]["c5"]:
            raise MvpError(f"--as {name}: that run has no optimized outcomes for {det}/{group}")
    trials = [k for k in tables[0][1]["trial"] if all(k in at for _, _, at in tables[1:])]
    if not trials:
        raise MvpError(f"{det}/{group}: the runs share no trial (same params, overlapping trials?)")
    name0, t0, at0 = tables[0]
    for name, t, at in tables[1:]:
        for k in trials:
            i, j = at0[k], at[k]
            if t0["object"][i] != t["object"][j] or any(
                t0[c]["initial"][i] != t[c]["initial"][j] for c in ("c1", "c5")
            ):
                raise MvpError(
                    f"{det}/{group} trial {k}: {name0} and {name} differ in the object or the "
                    "initial view's outcomes; they are not the same trials (same params and seed?)"
                )
    out: dict[str, Any] = {
        "trial": np.asarray(trials),
        "object": [t0["object"][at0[k]] for k in trials],
        "c1": {},
        "c5": {},
    }
    # (table, its trial index, [(its method, the joined name)]): runs first, then the aliases
    sources = [(t, at, [(m, m) for m in t["c5"]]) for _, t, at in tables[: len(runs)]]
    sources += [
        (t, at, [("optimized", name)])
        for (name, _, _), (_, t, at) in zip(aliases, tables[len(runs) :], strict=True)
    ]
    for t, at, names in sources:
        for src, dst in names:
            if dst not in out["c5"]:  # the first run that has a method gives it
                for c in ("c1", "c5"):
                    out[c][dst] = [t[c][src][at[k]] for k in trials]
    return out


def wall_mask(
    runs: Sequence[tuple[str, dict]], joined: dict, group: str, params, optima: dict
) -> tuple[np.ndarray, dict[str, int] | None]:
    """(n,) bool: each joined trial's object pose is a wall pose; and, when a run's
    ``per_trial_view`` has a ``label`` view for every such trial, {"wall", "elsewhere"}: the
    trials of each where that view left Eq. 1's position (the label relook clamped it).

    The pose is the trial's draw (``pipeline.evaluation.world.draw_scene``, what the samples
    stage tests too), redrawn from ``params``: the runs' own params, or the objects disagree
    (MvpError).  It lies within a millimetre of the settled pose a run records."""
    from pipeline.dataset.samples import at_wall
    from pipeline.evaluation.run import eval_catalog
    from pipeline.evaluation.world import Job, draw_scene
    from pipeline.geometry import best_position
    from pipeline.sim.layout import Layout

    cat = eval_catalog(params, ".")
    groups = {g: tuple(i for i, o in enumerate(cat) if o.group == g) for g in GROUPS}
    job = Job(params, "", ".", optima, groups, objects=tuple(cat))
    layout = Layout.from_config(params.scene)
    rec = next(
        (
            r["per_trial_view"][group]
            for _, r in runs
            if "label" in r.get("per_trial_view", {}).get(group, {}).get("pose", {})
        ),
        None,
    )
    at = {} if rec is None else {k: i for i, k in enumerate(rec["trial"])}
    moved = (
        None
        if rec is None or any(k not in at for k in joined["trial"])
        else {"wall": 0, "elsewhere": 0}
    )
    wall = np.zeros(len(joined["trial"]), dtype=bool)
    for n, k in enumerate(joined["trial"]):
        j, placements, _ = draw_scene(job, group, int(k))
        oid = cat[j].object_id
        if oid != joined["object"][n]:
            raise MvpError(
                f"{group} trial {k}: these params draw object {oid}, the runs hold "
                f"{joined['object'][n]}; pass the params the runs were made with (--params)"
            )
        opt = optima.get(oid)
        if opt is None or opt.get("status") not in ("ok", "fallback"):
            raise MvpError(f"{group} trial {k}: object {oid} has no optimum in the optima file")
        pose = np.concatenate([placements[0].pos, placements[0].quat])
        wall[n] = at_wall(opt, pose, params.views, layout)
        view = None if moved is None else rec["pose"]["label"][at[k]]
        if view is not None:  # against the settled pose the relook used
            s0 = np.asarray(rec["obj_pose"][at[k]], dtype=np.float64)
            t = best_position(s0[:3], s0[3:], np.asarray(opt["position"], dtype=np.float64))
            if np.linalg.norm(np.asarray(view[:3]) - t) > MOVED_M:
                moved["wall" if wall[n] else "elsewhere"] += 1
    return wall, moved


def route_flags(
    aliases: Sequence[tuple[str, str, dict]], joined: dict, group: str
) -> dict[str, np.ndarray]:
    """{NAME: (n,) bool} for each ``--as`` run of a routed checkpoint that recorded its route on
    every joined trial: where its wall network answered."""
    out: dict[str, np.ndarray] = {}
    for name, _, run in aliases:
        rec = run.get("per_trial_view", {}).get(group, {})
        if "routed" not in rec:
            continue
        at = {k: i for i, k in enumerate(rec["trial"])}
        if any(int(k) not in at for k in joined["trial"]):
            continue  # a joined continuation without its record
        out[name] = np.array([bool(rec["routed"][at[int(k)]]) for k in joined["trial"]])
    return out


def add_by_route(
    joined: dict, flags: dict[str, np.ndarray], name: str, routed: str, elsewhere: str
) -> None:
    """Method ``name`` in ``joined``: the routed run ``routed``'s outcomes where its wall network
    answered, ``elsewhere``'s at the other trials.  Not privileged: the route is the test
    network's, from the observation.  Since every method's draws are keyed by trial and name,
    this is what a checkpoint with the same test network and ``elsewhere``'s network as primary
    would score (docs/wall_policy.md checks it against such a run, trial for trial)."""
    if routed not in flags:
        raise MvpError(
            f"--by-route {name}: {routed!r} is no --as run with a route on every joined trial"
        )
    for m in (routed, elsewhere):
        if m not in joined["c5"]:
            raise MvpError(f"--by-route {name}: method {m!r} is in none of the runs")
    if name in joined["c5"]:
        raise MvpError(f"--by-route {name}: a run already has a method of that name")
    for c in ("c1", "c5"):
        joined[c][name] = [
            joined[c][routed if f else elsewhere][i] for i, f in enumerate(flags[routed].tolist())
        ]


def routed_counts(
    aliases: Sequence[tuple[str, str, dict]], joined: dict, wall: np.ndarray, group: str
) -> dict[str, dict[str, int]]:
    """For each ``--as`` run of a routed checkpoint (its ``per_trial_view`` has ``routed``,
    docs/wall_policy.md): {NAME: {"wall", "elsewhere"}}, the joined trials of each kind where its
    wall network answered.  A run's routing is known only on the trials it recorded."""
    return {
        name: {"wall": int((f & wall).sum()), "elsewhere": int((f & ~wall).sum())}
        for name, f in route_flags(aliases, joined, group).items()
    }


def add_hybrid(joined: dict, wall: np.ndarray, name: str, at_walls: str, elsewhere: str) -> None:
    """Method ``name`` in ``joined``: ``at_walls``'s outcomes at the wall poses, ``elsewhere``'s at
    the rest.  A privileged policy when either needs the object's true pose to know which (no
    relook knows whether a pose is a wall pose): what a network that learned both would reach."""
    for m in (at_walls, elsewhere):
        if m not in joined["c5"]:
            raise MvpError(f"--hybrid {name}: method {m!r} is in none of the runs")
    if name in joined["c5"]:
        raise MvpError(f"--hybrid {name}: a run already has a method of that name; pick another")
    for c in ("c1", "c5"):
        joined[c][name] = [
            joined[c][at_walls if w else elsewhere][i] for i, w in enumerate(wall.tolist())
        ]


def _counts(joined: dict, m: str, sel: np.ndarray) -> TrialCounts:
    c1 = np.asarray([joined["c1"][m][i] for i in np.flatnonzero(sel)], dtype=np.int64)
    c5 = np.asarray([joined["c5"][m][i] for i in np.flatnonzero(sel)], dtype=np.int64)
    return TrialCounts(c1, c5, TOP_N)


def split_table(
    joined: dict,
    wall: np.ndarray,
    methods: Sequence[str],
    shares: Sequence[str],
    boot: int,
    pairs: Sequence[tuple[str, str]] = (),
) -> dict[str, Any]:
    """Per split: n, each method's SR-5 gain over initial [CI], each share [CI] (None where the
    reference gains nothing there) and each pair's paired difference A − B [CI].  A trial counts
    where every method and reference applied."""
    names = list(dict.fromkeys(["initial", *methods, *shares, *(m for p in pairs for m in p)]))
    for m in names:
        if m not in joined["c5"]:
            raise MvpError(
                f"method {m!r} is in none of the runs (pick others with --methods/--share)"
            )
    ok = np.array(
        [all(joined["c5"][m][i] is not None for m in names) for i in range(len(joined["trial"]))],
        dtype=bool,
    )
    out: dict[str, Any] = {}
    for split in SPLITS:
        sel = ok & {"all": np.ones_like(wall), "wall": wall, "elsewhere": ~wall}[split]
        row: dict[str, Any] = {"trials": int(sel.sum()), "gain": {}, "share": {}, "diff": {}}
        if sel.sum() == 0:
            out[split] = row
            continue
        rng = np.random.default_rng([2, int(sel.sum())])
        base = _counts(joined, "initial", sel)
        for m in dict.fromkeys([*methods, *shares]):
            d = paired_bootstrap(base, _counts(joined, m, sel), rng, boot)["sr5"]
            row["gain"][m] = [d.diff, d.low, d.high]
        for ref in shares:
            for m in methods:
                if m == ref:
                    continue
                s = paired_share(
                    base, _counts(joined, m, sel), _counts(joined, ref, sel), rng, boot
                )
                row["share"][f"{m}/{ref}"] = None if s is None else [s.diff, s.low, s.high]
        for ma, mb in pairs:
            d = paired_bootstrap(_counts(joined, mb, sel), _counts(joined, ma, sel), rng, boot)
            row["diff"][f"{ma}-{mb}"] = [d["sr5"].diff, d["sr5"].low, d["sr5"].high]
        out[split] = row
    return out


def _fmt(x: Sequence[float] | None, pct: bool = False) -> str:
    if x is None:
        return "—"
    u = " %" if pct else ""
    if pct:
        return f"{x[0]:.0f}{u} [{x[1]:.0f}, {x[2]:.0f}]"
    return f"{x[0]:+.1f} [{x[1]:+.1f}, {x[2]:+.1f}]"


def markdown(res: dict, methods: Sequence[str], shares: Sequence[str], det: str) -> str:
    gains = list(dict.fromkeys([*methods, *shares]))
    pairs = [f"{m}/{r}" for r in shares for m in methods if m != r]
    diffs = [f"{a}-{b}" for a, b in res.get("pairs", [])]
    head = (
        ["Group", "Poses", "Trials"]
        + [f"{m} − initial" for m in gains]
        + [f"{p.split('/')[0]}: share of {p.split('/')[1]}'s" for p in pairs]
        + [d.replace("-", " − ", 1) for d in diffs]
    )
    lines = [
        f"SR-5 gain over the initial view, points, paired 95 % bootstrap CI ({det}); "
        "wall = Eq. 1 carries the optimum out of the admissible region",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for g, per in res["groups"].items():
        for split in SPLITS:
            r = per["splits"][split]
            cells = [g, split, str(r["trials"])]
            cells += [_fmt(r["gain"].get(m)) for m in gains]
            cells += [_fmt(r["share"].get(p), pct=True) for p in pairs]
            cells += [_fmt(r["diff"].get(d)) for d in diffs]
            lines.append("| " + " | ".join(cells) + " |")
    for g, per in res["groups"].items():
        if per["label_moved"] is not None:
            n_wall = per["splits"]["wall"]["trials"]
            lines.append(
                f"\n{g}: the label relook left Eq. 1's position at {per['label_moved']['wall']} "
                f"wall poses and {per['label_moved']['elsewhere']} others "
                f"({n_wall} wall poses among the joined trials)"
            )
        for name, c in per.get("routed", {}).items():
            n_wall = per["splits"]["wall"]["trials"]
            n_else = per["splits"]["elsewhere"]["trials"]
            lines.append(
                f"\n{g}: {name}'s wall network answered at {c['wall']} of {n_wall} wall poses "
                f"and {c['elsewhere']} of {n_else} others"
            )
    return "\n".join(lines) + "\n"


def figure(res: dict, methods: Sequence[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = list(res["groups"])
    fig, axes = plt.subplots(1, len(groups), figsize=(5.2 * len(groups), 3.8), squeeze=False)
    width = 0.8 / len(methods)
    for ax, g in zip(axes[0], groups, strict=True):
        splits = res["groups"][g]["splits"]
        for k, m in enumerate(methods):
            x = np.arange(len(SPLITS)) + (k - (len(methods) - 1) / 2) * width
            val = [splits[s]["gain"].get(m) for s in SPLITS]
            y = np.array([np.nan if v is None else v[0] for v in val])
            err = np.array([[0, 0] if v is None else [v[0] - v[1], v[2] - v[0]] for v in val]).T
            ax.bar(x, y, width, yerr=err, capsize=3, label=m)
        ax.set_xticks(
            np.arange(len(SPLITS)), [f"{s}\n({splits[s]['trials']} trials)" for s in SPLITS]
        )
        ax.axhline(0, color="k", lw=0.8)
        ax.set_title(f"{g} objects")
        ax.set_ylabel("SR-5 − initial (points)")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(
        "Gain over the initial view at the wall poses (Eq. 1's optimum out of the region) and "
        "elsewhere",
        fontsize=9,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_png(fig, path)


def _compositions(
    specs: Sequence[str], flag: str, form: str, methods: list[str]
) -> list[tuple[str, str, str]]:
    """``NAME=A:B`` options as (NAME, A, B), each NAME appended to ``methods``."""
    out = []
    for spec in specs:
        name, sep, rest = spec.partition("=")
        first, sep2, second = rest.partition(":")
        if not (sep and sep2 and name and first and second):
            raise MvpError(f"{flag} {spec!r}: write it NAME={form}")
        out.append((name, first, second))
        if name not in methods:
            methods.append(name)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "runs",
        nargs="+",
        help="mvp results metrics on the same trials (A.json+B.json: a run and its continuation)",
    )
    ap.add_argument(
        "--as",
        dest="aliases",
        action="append",
        default=[],
        metavar="NAME=RUN.json",
        help="another run whose `optimized` joins as method NAME",
    )
    ap.add_argument("--methods", default="optimized,label,oracle")
    ap.add_argument("--share", default="oracle,label", help="references of the shares ('' = none)")
    ap.add_argument(
        "--pairs", default="", help="paired differences to print, e.g. optimized-label,label-oracle"
    )
    ap.add_argument(
        "--by-route",
        action="append",
        default=[],
        metavar="NAME=ROUTED:ELSEWHERE",
        help="a method made of the --as routed run ROUTED's outcomes where its wall network "
        "answered and ELSEWHERE's at the rest (what a checkpoint with ROUTED's test and "
        "ELSEWHERE's network as primary scores)",
    )
    ap.add_argument(
        "--hybrid",
        action="append",
        default=[],
        metavar="NAME=WALL:ELSEWHERE",
        help="a method made of WALL's outcomes at the wall poses and ELSEWHERE's at the rest",
    )
    ap.add_argument("--detector", default="antipodal")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--optima", type=Path, default=Path("data/optima.json"))
    ap.add_argument("--bootstrap", type=int, default=4000)
    ap.add_argument("--json", type=Path, help="write the table's values here")
    ap.add_argument("--markdown", type=Path, help="write the printed table here too")
    ap.add_argument("--figure", type=Path)
    a = ap.parse_args(argv)
    from pipeline.config import load_params

    try:
        methods = [m.strip() for m in a.methods.split(",") if m.strip()]
        shares = [m.strip() for m in a.share.split(",") if m.strip()]
        pairs = []
        for spec in (x.strip() for x in a.pairs.split(",") if x.strip()):
            pa, sep, pb = spec.partition("-")
            if not sep or not pa or not pb:
                raise MvpError(f"--pairs {spec!r}: write each pair A-B (method names)")
            pairs.append((pa, pb))
        runs = [(p, _load(p)) for p in a.runs]
        aliases = []
        for spec in a.aliases:
            name, sep, file = spec.partition("=")
            if not sep or not name or not file:
                raise MvpError(f"--as {spec!r}: write it NAME=RUN.json")
            aliases.append((name, file, _load(file)))
            if name not in methods:
                methods.append(name)
        hybrids = _compositions(a.hybrid, "--hybrid", "WALL_METHOD:ELSEWHERE_METHOD", methods)
        by_route = _compositions(a.by_route, "--by-route", "ROUTED_RUN:ELSEWHERE_METHOD", methods)
        params = load_params(a.params)
        if not a.optima.exists():
            raise MvpError(f"{a.optima}: no optima; write them with `dvc repro optimum`")
        optima = json.loads(a.optima.read_text())
        res: dict[str, Any] = {
            "detector": a.detector,
            "methods": methods,
            "shares": shares,
            "pairs": pairs,
            "hybrids": hybrids,
            **({"by_route": by_route} if by_route else {}),
            "runs": list(a.runs),
            "groups": {},
        }
        for g in GROUPS:
            if not any(g in r.get("per_trial", {}).get(a.detector, {}) for _, r in runs):
                continue
            joined = join_runs(runs, aliases, a.detector, g)
            wall, moved = wall_mask(runs, joined, g, params, optima)
            for name, hw, he in hybrids:
                add_hybrid(joined, wall, name, hw, he)
            flags = route_flags(aliases, joined, g) if by_route else {}
            for name, hr, he in by_route:
                add_by_route(joined, flags, name, hr, he)
            res["groups"][g] = {
                "splits": split_table(joined, wall, methods, shares, a.bootstrap, pairs),
                "label_moved": moved,
            }
            routed = routed_counts(aliases, joined, wall, g)
            if routed:  # only with a routed checkpoint's run: older tables stay as they were
                res["groups"][g]["routed"] = routed
        if not res["groups"]:
            raise MvpError(f"no run has per_trial counts for the {a.detector} detector")
    except MvpError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    table = markdown(res, methods, shares, a.detector)
    print(table, end="")
    if a.markdown:
        with atomic_file(a.markdown) as tmp:
            tmp.write_text(table)
    if a.json:  # an unbounded share bound (the reference's gain crosses zero) is written null
        write_json(a.json, finite(res))
    if a.figure:
        figure(res, methods, a.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
