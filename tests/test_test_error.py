"""scripts/test_error.py: test-split errors of a checkpoint or an ensemble, as decisions run it."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.config import ModelConfig, TrainConfig
from pipeline.dataset.loader import SamplesDataset, make_loader
from pipeline.errors import MvpError
from pipeline.inference import checkpoint_payload, ensemble_payload, params_hash
from pipeline.model.mvpnet import build_model
from pipeline.training import pose_errors, predict_split
from tests.samples_fixture import write_synthetic_samples

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "test_error.py"
SPEC = importlib.util.spec_from_file_location("test_error_script", SCRIPT)
script = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(script)

CFG = ModelConfig(width=16, layers=1, heads=2, centroids=4, mask_base_width=4)


def _checkpoint(d: Path, seed: int, n_points: int = 64) -> tuple[Path, torch.nn.Module]:
    torch.manual_seed(seed)
    net = build_model(CFG).eval()
    with torch.no_grad():
        for p in net.head.parameters():
            p.normal_(0.0, 0.3)
    path = d / f"m{seed}.pt"
    phash = params_hash(CFG, TrainConfig(seed=seed))
    torch.save(checkpoint_payload(net, CFG, n_points, 32, phash), path)
    return path, net


def test_errors_are_the_networks_and_the_ensembles_mean(tmp_path):
    samples = write_synthetic_samples(tmp_path / "s.zarr", 4, 12)
    (a, net_a), (b, net_b) = _checkpoint(tmp_path, 0), _checkpoint(tmp_path, 1)
    torch.save(ensemble_payload([a, b]), tmp_path / "e.pt")
    loader = make_loader(SamplesDataset(samples, "test", shuffle=False), 32)
    pa, pb = (predict_split(n, loader, torch.device("cpu")) for n in (net_a, net_b))
    assert script.test_errors(samples, a) == pytest.approx(pose_errors(*pa), rel=1e-5)
    dt = (pa[0] + pb[0]) / 2  # the ensemble's Δt is the members' mean
    got = script.test_errors(samples, tmp_path / "e.pt")
    want = 100 * np.linalg.norm(dt - pa[2], axis=-1).mean()
    assert got["trans_err_cm"] == pytest.approx(want, rel=1e-5)
    assert got["trans_err_cm"] != pytest.approx(pose_errors(*pa)["trans_err_cm"], rel=1e-3)
    res = subprocess.run(
        [sys.executable, str(SCRIPT), str(samples), str(a), str(tmp_path / "e.pt")],
        capture_output=True,
        text=True,
        check=True,
    )
    assert f"| {a} | {pose_errors(*pa)['trans_err_cm']:.2f} |" in res.stdout, res.stdout


def test_a_store_of_other_input_sizes_is_refused(tmp_path):
    samples = write_synthetic_samples(tmp_path / "s.zarr", 2, 2)
    path, _ = _checkpoint(tmp_path, 0, n_points=128)
    with pytest.raises(MvpError, match="made for 128 points"):
        script.test_errors(samples, path)
