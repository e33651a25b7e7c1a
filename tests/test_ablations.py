"""scripts/ablations.py: variants, the markdown tables (synthetic metrics) and result collection."""

from __future__ import annotations

import importlib.util
import json
import re

import pytest

from pipeline.config import ModelConfig
from tests.conftest import REPO

_spec = importlib.util.spec_from_file_location("ablations", REPO / "scripts" / "ablations.py")
abl = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(abl)


def fake_metrics(base: float, detector: str = "antipodal") -> dict:
    """An evaluate.json shaped dict: SR values derived from ``base`` so every cell is distinct."""
    out: dict = {detector: {}}
    for gi, g in enumerate(("similar", "novel")):
        out[detector][g] = {
            m: {"sr1": base + 10 * gi + mi, "sr5": base + 10 * gi + mi + 0.25, "travel_m": 0.1}
            for mi, m in enumerate(("initial", "optimized", "random"))
        }
    out["ci"] = {}
    return out


def table_rows(md: str, title_part: str) -> dict[str, list[str]]:
    """{row label: cells} of the table under the heading containing ``title_part``."""
    section = md.split(f"{title_part}", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        if line.startswith("| ") and not line.startswith("| Variant"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = cells[1:]
    return rows


def test_variants_are_valid_and_each_changes_one_axis():
    v = abl.variants()
    assert list(v)[-1] == "full" and v["full"] == abl.BASE
    assert len(v) == 8  # the full model shared by the three tables
    for vid, settings in v.items():
        ModelConfig(**{k.removeprefix("model."): val for k, val in settings.items()})
        changed = {k for k in settings if settings[k] != abl.BASE[k]}
        assert len(changed) == (0 if vid == "full" else 1), (vid, changed)
    assert len({json.dumps(s, sort_keys=True) for s in v.values()}) == len(v)


def test_tables_layout_values_and_best_in_bold():
    results = {vid: fake_metrics(40.0 + i) for i, vid in enumerate(abl.variants())}
    md = abl.ablation_tables(results)
    assert md.count("| Variant | Similar SR-1 | Similar SR-5 | Novel SR-1 | Novel SR-5 |") == 3
    rows = table_rows(md, "input modalities")
    assert list(rows) == ["Point Cloud + Mask (Ours)", "w/o Point Cloud", "w/o Mask"]
    # full is the last variant -> the largest base (47); optimized is method index 1
    assert rows["Point Cloud + Mask (Ours)"] == ["**48.0**", "**48.2**", "**58.0**", "**58.2**"]
    i = list(abl.variants()).index("mask_only")
    assert rows["w/o Point Cloud"] == [
        f"{41 + i:.1f}",
        f"{41.25 + i:.1f}",
        f"{51 + i:.1f}",
        f"{51.25 + i:.1f}",
    ]
    arch = table_rows(md, "network architecture")
    assert list(arch) == ["MVPNet (Ours)", "w/o PointNet++", "w/o PointNeXt", "w/o Transformer"]
    enc = table_rows(md, "point cloud encoders")
    assert len(enc) == 3
    # the initial (no relook) rates of the full model are reported under every table
    assert md.count("similar SR-1 47.0 / SR-5 47.2") == 3


def test_missing_and_failed_variants_read_as_dashes_with_reason():
    results = {vid: fake_metrics(30.0) for vid in abl.variants()}
    results["no_transformer"] = None
    del results["points_only"]
    results["mask_only"] = {"antipodal": {"similar": {"optimized": {"sr1": 90.0}}}}  # partial
    md = abl.ablation_tables(results, notes={"no_transformer": "dvc exp run exited 2"})
    arch = table_rows(md, "network architecture")
    assert arch["w/o Transformer"] == ["–"] * 4
    assert "`no_transformer`: dvc exp run exited 2" in md
    mods = table_rows(md, "input modalities")
    assert mods["w/o Mask"] == ["–"] * 4
    assert mods["w/o Point Cloud"] == ["**90.0**", "–", "–", "–"]
    # a tie for best is bold in every tied row
    assert arch["MVPNet (Ours)"][0] == arch["w/o PointNet++"][0] == "**31.0**"


def test_other_detector_and_no_metrics_at_all():
    results = {vid: fake_metrics(20.0, detector="tsdf") for vid in abl.variants()}
    md = abl.ablation_tables(results, detector="tsdf")
    assert "detector `tsdf`" in md and "**21.0**" in md
    md_none = abl.ablation_tables({})
    assert md_none.count("| – | – | – | – |") == 10 and "Initial view" not in md_none
    assert not re.search(r"\d+\.\d", md_none.split("\n", 3)[3])


def test_collect_from_exp_show_json():
    m = fake_metrics(50.0)
    show = [
        {"rev": "workspace", "name": None, "data": {"metrics": {}}, "experiments": None},
        {
            "rev": "abc",
            "name": "main",
            "data": {},
            "experiments": [
                {
                    "revs": [
                        {
                            "rev": "def",
                            "name": "abl-full-1",
                            "data": {"metrics": {"metrics/evaluate.json": {"data": m}}},
                        }
                    ]
                },
                {
                    "revs": [
                        {
                            "rev": "fed",
                            "name": "abl-mask_only-1",
                            "data": {"metrics": {"metrics/evaluate.json": {"error": "x"}}},
                        }
                    ]
                },
            ],
        },
    ]
    found: dict = {}
    abl._find_named(show, {"abl-full-1", "abl-mask_only-1", "abl-gone-1"}, found)
    assert set(found) == {"abl-full-1", "abl-mask_only-1"}
    assert abl.metrics_of(found["abl-full-1"]) == m
    assert abl.metrics_of(found["abl-mask_only-1"]) is None


def test_report_only_roundtrip_and_dry_run(tmp_path, capsys):
    results = {vid: fake_metrics(10.0) for vid in abl.variants()}
    res_path, rep = tmp_path / "abl.json", tmp_path / "abl.md"
    res_path.write_text(json.dumps({"results": results, "notes": {}}))
    assert abl.main(["--report-only", "--results", str(res_path), "--report", str(rep)]) == 0
    assert rep.read_text() == abl.ablation_tables(results)
    assert abl.main(["--dry-run", "--set", "train.epochs=1"]) == 0
    cmds = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("+ dvc exp run")]
    assert len(cmds) == 8 and all("-S train.epochs=1" in c for c in cmds)
    assert "model.fusion=mlp" in cmds[list(abl.variants()).index("no_transformer")]
    assert abl.main(["--dry-run", "--only", "mask_only", "--only", "full"]) == 0
    cmds = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("+ dvc exp run")]
    assert len(cmds) == 2 and "model.modalities=mask " in cmds[0]
    assert "model.modalities=points_mask" in cmds[1]
    with pytest.raises(SystemExit, match="unknown variant"):
        abl.variants(["nope"])


@pytest.mark.parametrize("bad", [{"antipodal": None}, {"antipodal": {"similar": []}}, None])
def test_rates_tolerates_malformed_metrics(bad):
    assert set(abl.rates(bad, "antipodal", "optimized").values()) == {None}


def test_point_encoder_registry_config_and_ablations_agree():
    """One registry: the config's choices, ENCODER_SETS, the model's factories and the ablation
    variants are all read from pipeline.model.registry."""
    import typing

    from pipeline.model import mvpnet, registry

    sets = list(registry.POINT_ENCODER_SETS)
    choices = typing.get_args(ModelConfig.model_fields["point_encoders"].annotation)
    assert list(choices) == sets == list(mvpnet.ENCODER_SETS)
    assert ModelConfig().point_encoders == registry.DEFAULT_POINT_ENCODERS == sets[0]
    assert abl.BASE["model.point_encoders"] == registry.DEFAULT_POINT_ENCODERS
    assert mvpnet.POINT_ENCODERS is registry.POINT_ENCODERS
    used = {e for s in registry.ENCODER_SETS.values() for e in s}
    assert used == set(registry.POINT_ENCODERS)  # every encoder is in some set, none unknown
    # every non-default set is exactly one ablation variant, which selects it
    by_set = {
        s["model.point_encoders"]: vid
        for vid, s in abl.variants().items()
        if s["model.point_encoders"] != abl.BASE["model.point_encoders"]
    }
    assert set(by_set) == set(sets[1:])
    for name, vid in by_set.items():
        assert registry.POINT_ENCODER_SETS[name].ablation.variant == vid
