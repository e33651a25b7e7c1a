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
        # registry names: a typo fails when params load, not when the stage reaches it
        ("evaluate: {detectors: [antipodl]}", "evaluate.detectors.0: Input should be 'antipodal'"),
        ("evaluate: {detectors: []}", "evaluate.detectors is empty"),
        ("evaluate: {detectors: [tsdf, tsdf]}", "lists a detector twice"),
        ("evaluate: {methods: [optimized, initial]}", "evaluate.methods.*list 'initial' first"),
        ("evaluate: {methods: []}", "evaluate.methods.*list 'initial' first"),
        ("evaluate: {methods: [initial, random, random]}", "lists a method twice"),
        ("model: {point_encoders: pointnet3}", "model.point_encoders: Input should be"),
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


# objects.mesh_dir: the code's None means pybullet_data/random_urdfs, which params.yaml spells as
# the venv-relative path of that folder (the one key whose two spellings are the same setting)
SAME_SETTING = {("objects", "mesh_dir")}


def test_code_defaults_equal_params_yaml():
    """A section left out of a params file (or a key of it) means what params.yaml says."""
    from pipeline.config import Params

    raw = yaml.safe_load((REPO / "params.yaml").read_text())
    code = Params().model_dump(mode="json")
    assert set(raw) == set(code), "params.yaml and pipeline.config have different sections"
    diff = []
    for sec, values in raw.items():
        if not isinstance(values, dict):
            if values != code[sec]:
                diff.append(f"{sec}: params.yaml {values!r}, code {code[sec]!r}")
            continue
        assert set(values) == set(code[sec]), f"{sec}: keys differ from pipeline.config"
        for key, value in values.items():
            want = list(value) if isinstance(value, tuple) else value
            if (sec, key) not in SAME_SETTING and want != code[sec][key]:
                diff.append(f"{sec}.{key}: params.yaml {value!r}, code {code[sec][key]!r}")
    assert not diff, "code defaults drifted from params.yaml: " + "; ".join(diff)
    assert raw["objects"]["mesh_dir"].endswith("pybullet_data/random_urdfs")
    assert code["objects"]["mesh_dir"] is None


def test_detector_literal_is_the_evaluation_registry():
    import typing

    from pipeline.config import Detector, EvaluateConfig
    from pipeline.evaluation import DETECTORS

    assert list(typing.get_args(Detector)) == list(DETECTORS)
    assert set(EvaluateConfig().detectors) <= set(DETECTORS)
