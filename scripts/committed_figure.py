"""What the scripts that draw a figure from committed runs share (``sample_curve.py``,
``epoch_curve.py``): writing the PNG whole, and their command line (print the table; with
``--out``, draw the figure)."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from pathlib import Path

from pipeline.io import atomic_file


def save_png(fig, out: Path) -> None:
    """Write ``fig`` to ``out`` atomically (nothing half-written is left) and close it."""
    import matplotlib.pyplot as plt

    try:
        with atomic_file(out) as tmp:  # the temporary's name has no .png: say the format
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        plt.close(fig)


def cli(
    doc: str,
    rows: Callable[[], list],
    table: Callable[[list], str],
    plot: Callable[[list, Path], None],
    argv: Sequence[str] | None = None,
) -> None:
    """The scripts' ``main``: ``doc``'s first paragraph as the description, the table printed,
    the figure drawn with ``--out``."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="write the figure here (PNG)")
    args = ap.parse_args(argv)
    loaded = rows()
    print(table(loaded))
    if args.out is not None:
        plot(loaded, args.out)
        print(f"-> {args.out}")
