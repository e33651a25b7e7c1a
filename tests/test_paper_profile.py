"""`make paper`'s own command on the paper's shapes, end to end, in a throw-away git copy.

The paper profile takes hours on a big machine, so nothing else runs it; a shape that only the
paper's settings reach (1280x720 frames, 5 detection repeats, the wide 4-layer network, batch 16)
would otherwise first break on a user's cluster.  Here the Makefile's ``paper`` recipe runs
unchanged, on a copy of ``profiles/paper.yaml`` whose sizes alone are shrunk (views, optimum
views, samples, epochs, trials) and on the test meshes, and every stage must finish with the
paper's shapes in its outputs.
"""

from __future__ import annotations

import json
import os
import subprocess
import time

import pytest
import torch
import yaml
import zarr

from tests.conftest import REPO
from tests.test_pipeline_dvc import EVALUATE_OVERRIDES, commit_copy, copy_repo_with_meshes, sh

pytestmark = pytest.mark.slow

# the profile's sizes, shrunk; every other key of profiles/paper.yaml is kept as it is
SIZES = {
    ("render", "n_views"): 24,
    ("optimum", "top_m"): 13,  # the paper's 800 of 1500, as a share of the views
    ("samples", "count"): 32,
    ("train", "epochs"): 1,
    ("evaluate", "trials"): 1,
}


def _paper_recipe() -> str:
    """The command line `make paper` runs (its last recipe line; earlier ones are the set-up).

    Under `make test` this is a sub-make: without the parent's MAKEFLAGS / MAKELEVEL and with
    ``--no-print-directory`` it prints no "make[1]: Leaving directory" line after the recipe.
    """
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS")}
    out = subprocess.run(
        ["make", "--no-print-directory", "-n", "-B", "paper"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    line = out.splitlines()[-1]
    assert "profiles/paper.yaml" in line and "dvc exp run" in line, line
    return line


def test_make_paper_recipe_runs_every_stage_at_the_papers_shapes(tmp_path):
    root = tmp_path / "repo"
    root.mkdir()
    copy_repo_with_meshes(root)
    profile = yaml.safe_load((REPO / "profiles" / "paper.yaml").read_text())
    for (sec, key), value in SIZES.items():
        assert key in profile[sec], f"profiles/paper.yaml no longer sets {sec}.{key}"
        profile[sec][key] = value
    (root / "profiles" / "paper.yaml").write_text(yaml.safe_dump(profile, sort_keys=False))
    raw = yaml.safe_load((REPO / "params.yaml").read_text())  # the default, as `make paper` has
    raw["objects"].update(mesh_dir="tests/meshes", mesh_scale=0.01)
    raw["evaluate"].update({k: v for k, v in EVALUATE_OVERRIDES.items() if k != "trials"})
    (root / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    commit_copy(root, "paper-shaped copy")

    t0 = time.perf_counter()
    sh(root, "bash", "-c", _paper_recipe(), timeout=900)
    print(f"make paper's recipe on the shrunk profile: {time.perf_counter() - t0:.1f} s")

    used = yaml.safe_load((root / "params.yaml").read_text())  # the experiment's params
    assert (used["camera"]["width"], used["camera"]["height"]) == (1280, 720)
    assert used["model"]["width"] == 256 and used["train"]["batch_size"] == 16
    views = zarr.open_group(str(root / "data" / "views"), mode="r")
    group = views[next(iter(views.group_keys()))]
    assert group["cam_pose"].shape[0] == SIZES[("render", "n_views")]
    assert group.attrs["intrinsics"]["width"] == 1280
    ckpt = torch.load(root / "models" / "mvpnet.pt", map_location="cpu", weights_only=False)
    assert ckpt["model_config"]["width"] == 256 and ckpt["model_config"]["layers"] == 4
    evaluated = json.loads((root / "metrics" / "evaluate.json").read_text())
    groups = evaluated["antipodal"]
    assert groups and all(0.0 <= groups[g]["optimized"]["sr5"] <= 100.0 for g in groups)
