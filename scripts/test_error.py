"""Test-split pose errors of trained checkpoints, each as the evaluation runs it.

``metrics/train.json``'s test error is the training network's. This reads any checkpoint, an
ensemble from ``mvp ensemble`` included (docs/ensemble.md), loads its inference copy (BatchNorm
folded, as every decision runs it) and prints the mean translation and rotation error of its
predictions over a samples store's ``test`` split::

    python scripts/test_error.py data/samples.zarr models/mvpnet.pt ens.pt [--json out.json]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.errors import MvpError  # noqa: E402


def test_errors(samples: Path, checkpoint: Path, batch_size: int = 32) -> dict[str, float]:
    """{trans_err_cm, rot_err_deg} of ``checkpoint`` over ``samples``' test split."""
    import torch

    from pipeline.dataset.loader import SamplesDataset, make_loader
    from pipeline.inference import load_model
    from pipeline.training import pose_errors, predict_split

    model = load_model(checkpoint, trace=False)
    if model.wall is not None:
        raise MvpError(
            f"{checkpoint}: a routed checkpoint (mvp route), whose choice needs the admissible "
            "region; measure its primary and wall checkpoints one by one"
        )
    ds = SamplesDataset(samples, "test", shuffle=False)
    info = ds.info
    if (info.n_points, info.mask_size) != (model.n_points, model.mask_size):
        raise MvpError(
            f"{checkpoint}: made for {model.n_points} points and a {model.mask_size}² mask, "
            f"but {samples} holds {info.n_points} and {info.mask_size}²; use the store it was "
            "trained on"
        )
    with torch.no_grad():
        out = predict_split(model.net, make_loader(ds, batch_size), torch.device("cpu"))
    return pose_errors(*out)


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("samples", type=Path)
    ap.add_argument("checkpoints", type=Path, nargs="+")
    ap.add_argument("--json", type=Path, default=None, help="also write the errors here")
    args = ap.parse_args()
    rows = {str(c): test_errors(args.samples, c) for c in args.checkpoints}
    print("| checkpoint | test translation (cm) | test rotation (deg) |")
    print("|---|---|---|")
    for name, e in rows.items():
        print(f"| {name} | {e['trans_err_cm']:.2f} | {e['rot_err_deg']:.2f} |")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    try:
        main()
    except MvpError as err:
        sys.exit(f"test_error: {err}")
