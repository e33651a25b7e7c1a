"""pipeline.bench: the mesh writer's geometry, the shared options, and that the benchmarks use it."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from pipeline import bench
from tests.conftest import REPO

# label_views.py and quality_physics.py reach into the evaluation, which is being split (issue 14)
NOT_YET = {"label_views.py", "quality_physics.py"}


def _triangles(text: str) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[float(x) for x in ln.split()[1:]] for ln in text.splitlines() if ln[0] == "v"])
    f = np.array([[int(i) - 1 for i in ln.split()[1:]] for ln in text.splitlines() if ln[0] == "f"])
    return v, f


@pytest.mark.parametrize("inward", [False, True])
def test_box_is_closed_and_wound_as_asked(inward):
    v, f = _triangles(bench.box_obj((0.02, 0.03, 0.05), inward=inward))
    assert v.shape == (8, 3) and f.shape == (12, 3)
    np.testing.assert_allclose(np.abs(v), [[0.02, 0.03, 0.05]] * 8)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3)
    assert (outward < 0).all() if inward else (outward > 0).all()
    edges = {tuple(sorted(e)) for t in f for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    assert len(edges) == 18  # closed: every edge shared by two of the 12 triangles


def test_write_box_and_conftest_share_the_writer(tmp_path):
    from tests.conftest import box_obj

    p = bench.write_box(tmp_path, (1.0, 2.0, 3.0), "b.obj")
    assert p == tmp_path / "b.obj" and p.read_text() == bench.box_obj((1.0, 2.0, 3.0))
    assert box_obj((1.0, 2.0, 3.0)) == bench.box_obj((1.0, 2.0, 3.0), inward=True)


def test_overrides_workers_and_last_line(capsys):
    from pipeline.config import Params

    p = bench.with_overrides(Params(), ["train.epochs=3", "evaluate.detectors=[tsdf]"])
    assert p.train.epochs == 3 and p.evaluate.detectors == ("tsdf",)
    with pytest.raises(SystemExit, match="section.key=value"):
        bench.with_overrides(Params(), ["epochs=3"])
    with pytest.raises(Exception, match="evaluate.detectors.0"):
        bench.with_overrides(Params(), ["evaluate.detectors=[tsfd]"])
    assert bench.compute_for(1).scheduler == "synchronous"
    assert (bench.compute_for(3).scheduler, bench.compute_for(3).workers) == ("local", 3)
    args = bench.parser("doc\nmore", workers=2).parse_args(["--set", "a.b=1"])
    assert args.set == ["a.b=1"] and args.workers == 2
    print("progress")
    bench.emit({"x": 1.5})
    assert json.loads(capsys.readouterr().out.splitlines()[-1]) == {"x": 1.5}


@pytest.mark.parametrize(
    "script", sorted(p.name for p in (REPO / "benchmarks").glob("*.py") if p.name not in NOT_YET)
)
def test_benchmarks_use_the_harness(script):
    text = (REPO / "benchmarks" / script).read_text()
    assert "sys.path" not in text, "the package is installed editable: import pipeline directly"
    assert "from pipeline import bench" in text and "bench.emit(" in text
    assert not re.search(r"^\s*(PARAMS|params)\s*=\s*load_params", text, re.M), "params at import"
    assert not re.search(r"from pipeline\.\S+ import [^\n]*\b_[a-z]", text), "private helper"


def test_model_benchmark_counts_the_training_steps_flops():
    """``train_flops_over_matmul``'s numerator: FLOPs of one step, proportional to the batch."""
    import importlib.util

    from pipeline.config import Params

    spec = importlib.util.spec_from_file_location("bench_model", REPO / "benchmarks" / "model.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    tiny = {"width": 16, "layers": 1, "heads": 2, "centroids": 4, "mask_base_width": 4}
    flops = []
    for bs in (2, 4):
        p = Params()
        p = p.model_copy(
            update={
                "model": p.model.model_copy(update={**tiny, "input_frame": "world"}),
                "train": p.train.model_copy(update={"batch_size": bs}),
                "samples": p.samples.model_copy(update={"n_points": 64, "mask_size": 32}),
            }
        )
        flops.append((mod.train_flops(p, plain=True), mod.train_flops(p, plain=False)))
    assert flops[0][0] > 0
    assert flops[1][0] / flops[0][0] == pytest.approx(2.0, rel=0.05)
    # the fused step's executed FLOPs include its Gram products: never fewer than the model's
    assert all(executed >= model for model, executed in flops)
    assert mod.matmul_flops_per_s() > 1e6
