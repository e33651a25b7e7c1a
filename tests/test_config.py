"""Params: every profile validates; typos and bad values name the key."""

from __future__ import annotations

import copy

import pytest
import yaml

from pipeline.config import ConfigError, load_params, parse_params
from tests.conftest import REPO


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


@pytest.mark.parametrize("profile", ["paper.yaml", "tiny.yaml"])
def test_profiles_validate(profile):
    base = yaml.safe_load((REPO / "params.yaml").read_text())
    over = yaml.safe_load((REPO / "profiles" / profile).read_text())
    p = parse_params(_merge(base, over))
    if profile == "paper.yaml":
        assert p.render.n_views == 1500 and p.samples.count == 17000 and p.camera.width == 1280
        assert p.train.epochs == 100 and p.train.batch_size == 16 and p.evaluate.trials == 250


def test_default_params_validate():
    p = load_params(REPO / "params.yaml")
    assert p.compute.scheduler == "local"


def test_typo_names_the_key(tmp_path):
    f = tmp_path / "params.yaml"
    f.write_text("render:\n  n_veiws: 3\n")
    with pytest.raises(ConfigError, match=r"params.yaml: render.n_veiws"):
        load_params(f)


@pytest.mark.parametrize(
    "text, key",
    [
        ("compute:\n  scheduler: slurm\n", "compute.scheduler"),
        ("views:\n  distance_m: [0.6, 0.3]\n", "views.distance_m"),
        ("camera:\n  near_m: 2\n  far_m: 1\n", "camera"),
        ("model:\n  width: 30\n  heads: 4\n", "model"),
        ("[1, 2]\n", "mapping"),
    ],
)
def test_bad_values(tmp_path, text, key):
    f = tmp_path / "params.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=key):
        load_params(f)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such params file"):
        load_params(tmp_path / "nope.yaml")
