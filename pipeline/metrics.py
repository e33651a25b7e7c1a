"""Success-rate arithmetic of the paper (Procedure 1), paired bootstrap CIs, rank correlation and
declutter counting.

Procedure 1 per trial t executes the top-5 candidates of one view: ``c1[t]`` is 1 when the first
candidate lifted the object and ``c5[t]`` counts the successes among the (up to) five.  Then

    SR-1 = 100 * sum(c1) / n,        SR-5 = 100 * sum(c5) / (5 n)      (percent)

A view whose detector returned fewer than five grasps still divides by 5 (missing candidates
count as failures), exactly as the accumulators of Procedure 1 do.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from pipeline.errors import MvpError

TOP_N = 5


@dataclass(frozen=True)
class TrialCounts:
    """Per-trial counts of one method: c1 (n,) in {0, 1}, c5 (n,) in 0..top_n."""

    c1: np.ndarray
    c5: np.ndarray
    top_n: int = TOP_N

    def __post_init__(self) -> None:
        c1 = np.asarray(self.c1)
        c5 = np.asarray(self.c5)
        if c1.ndim != 1 or c1.shape != c5.shape:
            raise MvpError(
                f"c1 {c1.shape} and c5 {c5.shape} must be 1-D arrays of the same length "
                "(one entry per trial)"
            )
        if not np.isin(c1, (0, 1)).all():
            raise MvpError("c1 must be 0 or 1 per trial (did the first candidate succeed?)")
        if (c5 < 0).any() or (c5 > self.top_n).any() or (c5 < c1).any():
            raise MvpError(
                f"c5 must lie in [c1, {self.top_n}] per trial (successes among the top "
                f"{self.top_n}, which include the first)"
            )


def counts_from_outcomes(outcomes: Sequence[Sequence[bool]], top_n: int = TOP_N) -> TrialCounts:
    """Per-trial candidate outcomes (success of candidates 1..k, k <= top_n) -> c1, c5."""
    c1, c5 = [], []
    for t, row in enumerate(outcomes):
        row = [bool(x) for x in row]
        if len(row) > top_n:
            raise MvpError(
                f"outcomes[{t}] has {len(row)} candidates; execute at most evaluate.top_n="
                f"{top_n} per view"
            )
        c1.append(int(bool(row) and row[0]))
        c5.append(int(sum(row)))
    return TrialCounts(np.array(c1, dtype=np.int64), np.array(c5, dtype=np.int64), top_n)


def sr1(c: TrialCounts) -> float:
    """SR-1 in percent: sum(c1) / n * 100."""
    n = len(c.c1)
    if n == 0:
        raise MvpError("SR-1 of zero trials is undefined; run evaluate.trials >= 1")
    return 100.0 * float(np.sum(c.c1)) / n


def sr5(c: TrialCounts) -> float:
    """SR-5 in percent: sum(c5) / (top_n * n) * 100 (top_n = 5 in the paper)."""
    n = len(c.c5)
    if n == 0:
        raise MvpError("SR-5 of zero trials is undefined; run evaluate.trials >= 1")
    return 100.0 * float(np.sum(c.c5)) / (c.top_n * n)


@dataclass(frozen=True)
class PairedDiff:
    """SR(b) - SR(a) in percentage points with a percentile-bootstrap 95 % CI."""

    diff: float
    low: float
    high: float


def paired_bootstrap(
    a: TrialCounts, b: TrialCounts, rng: np.random.Generator, resamples: int = 2000
) -> dict[str, PairedDiff]:
    """Paired bootstrap of SR-1 and SR-5 differences (b - a) over the same trials.

    Trials are resampled with replacement (the same indices for both methods, since trial t of
    ``a`` and ``b`` shares the scene and S0); returns {"sr1": ..., "sr5": ...}, percentile 2.5 /
    97.5 % bounds.  ``resamples`` is ``evaluate.bootstrap``.
    """
    n = len(a.c1)
    if n == 0 or len(b.c1) != n:
        raise MvpError(
            f"paired bootstrap needs the same non-zero number of trials for both methods "
            f"(got {n} and {len(b.c1)}); evaluate both on the same trials"
        )
    if a.top_n != b.top_n:
        raise MvpError(f"top_n differs ({a.top_n} vs {b.top_n}); use one evaluate.top_n")
    if resamples < 1:
        raise MvpError(f"resamples={resamples}: set evaluate.bootstrap >= 100")
    idx = rng.integers(0, n, size=(resamples, n))  # (B, n)
    d1 = (b.c1 - a.c1).astype(np.float64)
    d5 = (b.c5 - a.c5).astype(np.float64) / a.top_n
    out = {}
    for key, d in (("sr1", d1), ("sr5", d5)):
        boots = 100.0 * d[idx].mean(axis=1)  # (B,)
        lo, hi = np.percentile(boots, [2.5, 97.5])
        out[key] = PairedDiff(100.0 * float(d.mean()), float(lo), float(hi))
    return out


def _check_paired(counts: Sequence[TrialCounts], resamples: int) -> int:
    n = len(counts[0].c1)
    if n == 0 or any(len(c.c1) != n for c in counts):
        raise MvpError(
            "paired bootstrap needs the same non-zero number of trials for every method "
            f"(got {[len(c.c1) for c in counts]}); evaluate them on the same trials"
        )
    if len({c.top_n for c in counts}) != 1:
        raise MvpError(f"top_n differs ({[c.top_n for c in counts]}); use one evaluate.top_n")
    if resamples < 1:
        raise MvpError(f"resamples={resamples}: set evaluate.bootstrap >= 100")
    return n


def paired_share(
    base: TrialCounts,
    method: TrialCounts,
    reference: TrialCounts,
    rng: np.random.Generator,
    resamples: int = 2000,
) -> PairedDiff | None:
    """The share (%) of a reference's SR-5 gain that a method realises, with an interval.

    share = mean(method.c5 - base.c5) / mean(reference.c5 - base.c5) x 100 over the same trials;
    the interval is the 2.5 / 97.5 % percentile of the ratio over paired resamples (the same
    trial indices for numerator and denominator).  Resamples whose reference gain is <= 0 make
    the ratio meaningless; they count as -inf / +inf by the numerator's sign, so a reference
    gain indistinguishable from zero gives an unbounded interval (None when the observed
    reference gain itself is <= 0: there is no gain to share).
    """
    n = _check_paired((base, method, reference), resamples)
    num = (method.c5 - base.c5).astype(np.float64)
    den = (reference.c5 - base.c5).astype(np.float64)
    if den.mean() <= 0:
        return None
    idx = rng.integers(0, n, size=(resamples, n))  # (B, n)
    lo, hi = share_interval(num[idx].mean(axis=1), den[idx].mean(axis=1))
    return PairedDiff(100.0 * float(num.mean() / den.mean()), lo, hi)


def share_interval(bn: np.ndarray, bd: np.ndarray) -> tuple[float, float]:
    """The 95 % percentile interval (%) of a share over resamples: numerators ``bn`` and
    reference gains ``bd``, (B,) each.  A resample whose reference gain is <= 0 counts as
    -inf / +inf by its numerator's sign (see :func:`paired_share`)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(bd > 0, 100.0 * bn / bd, np.where(bn >= 0, np.inf, -np.inf))
    lo, hi = np.percentile(ratio, [2.5, 97.5], method="nearest")  # no inf - inf
    return float(lo), float(hi)


def spearman(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Spearman rank correlation (rho, two-sided p) of two (n,) arrays, n >= 3."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.ndim != 1 or x.shape != y.shape or x.size < 3:
        raise MvpError(
            f"spearman needs two 1-D arrays of equal length >= 3, got {x.shape} and {y.shape}"
        )
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise MvpError("spearman: inputs contain NaN/inf; drop views without a score first")
    res = stats.spearmanr(x, y)
    return float(res.statistic), float(res.pvalue)


@dataclass(frozen=True)
class DeclutterResult:
    """GSR = successful attempts / attempts, DR = objects removed / objects (fractions)."""

    attempts: int
    successes: int
    objects: int
    removed: int

    @property
    def gsr(self) -> float:
        return self.successes / self.attempts if self.attempts else 0.0

    @property
    def dr(self) -> float:
        return self.removed / self.objects if self.objects else 0.0


def declutter_counts(attempts: Sequence[tuple[str, bool]], n_objects: int) -> DeclutterResult:
    """Count one declutter round from its attempt log.

    attempts:  chronological (object id grasped, success) pairs; a success removes the object.
    n_objects: objects in the pile at the start.
    An object counts as failed (given up) after two consecutive failed attempts on it (its own
    attempts; a success removes it, so any two failures on one object are consecutive ones);
    attempts logged on an object already removed or given up are an error in the log.
    """
    if n_objects < 0:
        raise MvpError(f"n_objects={n_objects} must be >= 0")
    streak: dict[str, int] = {}
    done: set[str] = set()
    removed = successes = 0
    for k, (obj, ok) in enumerate(attempts):
        if obj in done:
            raise MvpError(
                f"attempt {k} is on object {obj!r}, already removed or given up after two "
                "consecutive failures; stop attempting it"
            )
        if ok:
            successes += 1
            removed += 1
            done.add(obj)
        else:
            streak[obj] = streak.get(obj, 0) + 1
            if streak[obj] >= 2:
                done.add(obj)
    if removed > n_objects:
        raise MvpError(f"{removed} objects removed but only n_objects={n_objects} in the pile")
    return DeclutterResult(len(attempts), successes, n_objects, removed)


def paired_rows(
    a: dict, b: dict, det: str, group: str, ma: Sequence[str], mb: Sequence[str]
) -> np.ndarray:
    """Two runs' per-trial counts matched trial by trial: (n, 2 x (len(ma) + len(mb))) int64.

    Trials are matched by (group, trial) in each run's ``per_trial`` counts; the runs must agree
    on the object and the ``initial`` outcomes of every shared trial (same params and seed), else
    MvpError.  Trials where one of the methods did not apply are skipped.  Row layout: c1 and c5
    of each of A's methods ``ma``, then of each of B's ``mb``.
    """
    try:
        ta, tb = a["per_trial"][det][group], b["per_trial"][det][group]
    except KeyError:
        raise MvpError(f"{det}/{group}: a run has no per_trial counts; rerun it") from None
    ia = {t: i for i, t in enumerate(ta["trial"])}
    for run, names, t in (("A", ma, ta), ("B", mb, tb)):
        for m in names:
            if m not in t["c5"]:
                raise MvpError(f"{det}/{group}: method {m!r} not in run {run}")
    rows = []
    for j, t in enumerate(tb["trial"]):
        i = ia.get(t)
        if i is None:
            continue
        if ta["object"][i] != tb["object"][j] or any(
            ta[k]["initial"][i] != tb[k]["initial"][j] for k in ("c1", "c5")
        ):
            raise MvpError(
                f"{det}/{group} trial {t}: the runs differ in the object or the initial view's "
                "outcomes; they are not the same trials (same params and seed?)"
            )
        cells = [(ta, m, i) for m in ma] + [(tb, m, j) for m in mb]
        if any(tr["c5"][m][k] is None for tr, m, k in cells):
            continue  # a method did not apply to this trial in one of the runs
        rows.append([tr[c][m][k] for tr, m, k in cells for c in ("c1", "c5")])
    names = ", ".join([f"{m} in A" for m in ma] + [f"{m} in B" for m in mb])
    if not rows:
        raise MvpError(f"{det}/{group}: no trial ran {names}")
    return np.array(rows, dtype=np.int64)


def paired_runs(
    a: dict, b: dict, det: str, group: str, ma: str, mb: str, top_n: int = TOP_N, boot: int = 4000
) -> tuple[dict[str, PairedDiff], int]:
    """Pair two runs' metrics (``mvp results`` / ``mvp evaluate``) trial by trial: B.mb − A.ma.

    The trials are those of :func:`paired_rows`.  Returns {"sr1"/"sr5": PairedDiff} and the
    number of trials paired.
    """
    r = paired_rows(a, b, det, group, [ma], [mb])
    ca, cb = TrialCounts(r[:, 0], r[:, 1], top_n), TrialCounts(r[:, 2], r[:, 3], top_n)
    rng = np.random.default_rng([0, len(r)])
    return paired_bootstrap(ca, cb, rng, boot), len(r)


def paired_runs_share(
    a: dict, b: dict, det: str, group: str, ref: str, mb: str, top_n: int = TOP_N, boot: int = 4000
) -> tuple[PairedDiff | None, int]:
    """The share (%) of run A's ``ref`` gain over initial that run B's ``mb`` realises.

    :func:`paired_share` on the trials of :func:`paired_rows` (whose initial outcomes are the
    same in both runs): a new model (B: initial, optimized) against the label or the oracle of a
    committed run (A), without running those again.  None when A's ``ref`` gains nothing.
    """
    r = paired_rows(a, b, det, group, ["initial", ref], [mb])
    base, refc, mbc = (TrialCounts(r[:, k], r[:, k + 1], top_n) for k in (0, 2, 4))
    rng = np.random.default_rng([1, len(r)])
    return paired_share(base, mbc, refc, rng, boot), len(r)
