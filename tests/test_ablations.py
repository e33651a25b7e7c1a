"""scripts/ablations.py: variants, the markdown tables (synthetic metrics) and result collection."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.config import ModelConfig
from pipeline.errors import MvpError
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


# --- the make-results protocol ---------------------------------------------------------------


def paired_metrics(shift: int, n: int = 120) -> dict:
    """A ``mvp results`` metrics dict with per-trial counts on ``n`` trials per group: the same
    initial outcomes for every ``shift``; optimized gains ``shift`` grasps on every third trial."""
    rng = np.random.default_rng(5)
    out: dict = {"per_trial": {}}
    for det in ("antipodal", "tsdf"):
        out[det], out["per_trial"][det] = {}, {}
        for g in ("similar", "novel"):
            init = rng.integers(0, 5, n)
            opt = np.minimum(5, init + (np.arange(n) % 3 == 0) * shift)
            out["per_trial"][det][g] = {
                "trial": list(range(n)),
                "object": [f"o{t % 4}" for t in range(n)],
                "c1": {
                    "initial": [int(c > 2) for c in init],
                    "optimized": [int(c > 2) for c in opt],
                },
                "c5": {"initial": init.tolist(), "optimized": opt.tolist()},
            }
            out[det][g] = {
                m: {"sr1": 100.0 * np.mean(np.array(c) > 2), "sr5": 100.0 * np.mean(c) / 5}
                for m, c in (("initial", init), ("optimized", opt))
            }
    return out


def fake_runner(calls: list[list[str]], shift: int):
    """A stand-in for ``abl._run``: records each command and writes what ``mvp train`` (a
    checkpoint, test error 9 cm) or ``mvp results`` (``paired_metrics(shift)``) would."""

    def fake_run(cmd, dry):
        calls.append(cmd)
        out = Path(cmd[cmd.index("--metrics") + 1])
        out.parent.mkdir(parents=True, exist_ok=True)
        if cmd[1] == "train":
            Path(cmd[cmd.index("--model-out") + 1]).write_bytes(b"ck")
            out.write_text(json.dumps({"test": {"trans_err_cm": 9.0}}))
        else:
            out.write_text(json.dumps(paired_metrics(shift)))
        return subprocess.CompletedProcess(cmd, 0)

    return fake_run


def test_variant_params_apply_the_model_settings_and_extras():
    base = {"seed": 0, "model": {"width": 128}, "train": {"epochs": 8}}
    out = abl.variant_params(base, abl.variants()["mask_only"], ["train.epochs=2", "++x.y=[1, 2]"])
    assert out["model"]["modalities"] == "mask" and out["model"]["width"] == 128
    assert out["train"]["epochs"] == 2 and out["x"] == {"y": [1, 2]}
    assert base == {"seed": 0, "model": {"width": 128}, "train": {"epochs": 8}}  # not modified
    with pytest.raises(SystemExit, match="expected KEY=VALUE"):
        abl.variant_params(base, {}, ["train.epochs"])


def test_paired_tables_give_each_variant_its_paired_deltas():
    results = {vid: paired_metrics(1 if vid == "full" else 2) for vid in abl.variants()}
    results["points_only"] = None
    train = {vid: {"test": {"trans_err_cm": 6.5}} for vid in abl.variants()}
    md = abl.paired_tables(results, train, {"points_only": "mvp train exited 1"}, bootstrap=300)
    assert md.count("| Variant | Similar SR-5 | Δ vs full |") == 6  # 3 axes × 2 detectors
    rows = table_rows(md, "Tables II-III) — antipodal")
    full, mask = rows["Point Cloud + Mask (Ours)"], rows["w/o Point Cloud"]
    assert full[1] == "—" and full[-1] == "6.5"
    f = results["full"]["per_trial"]["antipodal"]["similar"]["c5"]["optimized"]
    m = results["mask_only"]["per_trial"]["antipodal"]["similar"]["c5"]["optimized"]
    want = 100 * (np.mean(m) - np.mean(f)) / 5
    assert mask[1].startswith(f"{want:+.1f} [")
    lo, hi = (float(x) for x in re.findall(r"\[([-+\d.]+), ([-+\d.]+)\]", mask[1])[0])
    assert 0 < lo <= want <= hi
    assert rows["w/o Mask"] == ["–"] * 7 and "`points_only`: mvp train exited 1" in md
    assert "similar SR-5" in md.split("Initial view, no relook:", 1)[1].split("\n")[0]
    assert "(120 trials)" in md
    # another scene in a variant's initial outcomes: refused, they are not paired trials
    results["mask_only"]["per_trial"]["antipodal"]["similar"]["c5"]["initial"][3] += 1
    with pytest.raises(MvpError, match="not the same trials"):
        abl.paired_tables(results, train, bootstrap=100)
    assert "missing: no paired rows" in abl.paired_tables({"mask_only": None}).lower()


def test_results_protocol_runs_trains_and_resumes(tmp_path, monkeypatch):
    """The command sequence, with ``_run`` standing in for the subprocesses (it writes what
    ``mvp train`` / ``mvp results`` would); a second run with the same settings reruns nothing,
    a changed setting reruns that variant."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "params.yaml").write_text("seed: 0\nmodel: {width: 128}\n")
    full_ck = tmp_path / "mvpnet.pt"
    full_ck.write_bytes(b"ck")
    (tmp_path / "metrics").mkdir()
    (tmp_path / "metrics" / "train.json").write_text(json.dumps({"test": {"trans_err_cm": 5.0}}))
    calls: list[list[str]] = []
    monkeypatch.setattr(abl, "_run", fake_runner(calls, shift=1))
    only = ["mask_only", "full"]
    results, notes, train = abl.run_results([], False, only, Path("params.yaml"), full_ck)
    assert [c[1] for c in calls] == ["train", "results", "results"]
    assert calls[2][calls[2].index("--checkpoint") + 1] == str(full_ck)  # full: not retrained
    assert "--methods" in calls[1] and calls[1][calls[1].index("--cgn-trials") + 1] == "0"
    vparams = yaml.safe_load((tmp_path / "models/ablations/mask_only/params.yaml").read_text())
    assert vparams["model"]["modalities"] == "mask" and vparams["model"]["width"] == 128
    assert (
        train["full"]["test"]["trans_err_cm"] == 5.0
        and train["mask_only"]["test"]["trans_err_cm"] == 9.0
    )
    assert set(results) == set(only) and not notes
    calls.clear()
    abl.run_results([], False, only, Path("params.yaml"), full_ck)
    assert calls == []  # resumed: everything is there
    abl.run_results(["train.epochs=1"], False, ["mask_only"], Path("params.yaml"), full_ck)
    assert [c[1] for c in calls] == ["train", "results"]

    def failing(cmd, dry):
        return subprocess.CompletedProcess(cmd, 3)

    monkeypatch.setattr(abl, "_run", failing)
    results, notes, _ = abl.run_results(
        ["train.epochs=2"], False, ["mask_only"], Path("params.yaml")
    )
    assert results == {"mask_only": None} and notes == {"mask_only": "mvp train exited 3"}
    assert not (tmp_path / "metrics/ablations/mask_only.json").exists()  # no stale metrics left


def test_results_protocol_report_only_and_dry_run(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "params.yaml").write_text("seed: 0\nmodel: {width: 128}\n")
    assert abl.main(["--protocol", "results", "--dry-run", "--only", "no_transformer"]) == 0
    cmds = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("+ mvp ")]
    assert [c.split()[2] for c in cmds] == ["train", "results"]
    assert not (tmp_path / "models").exists()  # a dry run writes nothing
    (tmp_path / "metrics/ablations").mkdir(parents=True)
    (tmp_path / "reports").mkdir()
    for vid, shift in (("full", 1), ("no_transformer", 0)):
        (tmp_path / f"metrics/ablations/{vid}.json").write_text(json.dumps(paired_metrics(shift)))
    saved = {"variants": ["no_transformer", "full"], "train": {}, "notes": {}}
    (tmp_path / "reports/ablations_results.json").write_text(json.dumps(saved))
    assert abl.main(["--protocol", "results", "--report-only"]) == 0
    md = (tmp_path / "reports/ablations_results.md").read_text()
    rows = table_rows(md, "Tables VI-VII) — tsdf")
    assert rows["MVPNet (Ours)"][1] == "—" and rows["w/o Transformer"][1].startswith("-")
    assert rows["w/o PointNet++"] == ["–"] * 7
    fig = tmp_path / "reports/figures/ablations_results.png"
    assert fig.is_file() and fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_results_protocol_takes_the_full_run_from_make_results_and_a_tag(tmp_path, monkeypatch):
    """``--full-metrics``: the full model is not run again, its ``make results`` metrics (with a
    Contact-GraspNet pass the variants lack) pair with the variants on the shared detectors;
    ``--tag``: the set lands in its own folders and report, the untagged one untouched."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "params.yaml").write_text("seed: 0\nmodel: {width: 128}\n")
    (tmp_path / "metrics").mkdir()
    (tmp_path / "metrics" / "train.json").write_text(json.dumps({"test": {"trans_err_cm": 5.0}}))
    full = paired_metrics(1)
    full["per_trial"]["contact_graspnet"] = {"similar": full["per_trial"]["tsdf"]["similar"]}
    (tmp_path / "metrics" / "results.json").write_text(json.dumps(full))
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports" / "ablations_results.md").write_text("the untagged set\n")
    calls: list[list[str]] = []
    monkeypatch.setattr(abl, "_run", fake_runner(calls, shift=0))
    argv = ["--protocol", "results", "--full-metrics", "metrics/results.json", "--tag", "bv"]
    assert abl.main([*argv, "--only", "mask_only", "--only", "full"]) == 0
    assert [c[1] for c in calls] == ["train", "results"]  # the variant only
    assert calls[0][calls[0].index("--model-out") + 1] == "models/ablations/bv/mask_only/mvpnet.pt"
    saved = json.loads((tmp_path / "metrics/ablations/bv/full.json").read_text())
    assert saved == full
    md = (tmp_path / "reports/ablations_results_bv.md").read_text()
    assert "figures/ablations_results_bv.png" in md and "contact_graspnet" not in md
    assert md.count("| Variant | Similar SR-5 | Δ vs full |") == 6  # antipodal and tsdf only
    rows = table_rows(md, "Tables II-III) — antipodal")
    assert rows["Point Cloud + Mask (Ours)"][-1] == "5.0" and rows["w/o Point Cloud"][-1] == "9.0"
    assert rows["w/o Point Cloud"][1].startswith("-")  # the variant gains nothing, full does
    assert (tmp_path / "reports/figures/ablations_results_bv.png").is_file()
    assert (tmp_path / "reports/ablations_results.md").read_text() == "the untagged set\n"
    assert not (tmp_path / "metrics/ablations/full.json").exists()
    # another --full-metrics file with the same params: the copy follows it
    full2 = paired_metrics(2)
    (tmp_path / "metrics" / "results2.json").write_text(json.dumps(full2))
    argv2 = ["--protocol", "results", "--full-metrics", "metrics/results2.json", "--tag", "bv"]
    assert abl.main([*argv2, "--only", "mask_only", "--only", "full"]) == 0
    assert json.loads((tmp_path / "metrics/ablations/bv/full.json").read_text()) == full2
    assert abl.main([*argv, "--only", "mask_only", "--only", "full"]) == 0
    md = (tmp_path / "reports/ablations_results_bv.md").read_text()
    # the report alone, from the tagged set's files
    assert abl.main(["--protocol", "results", "--tag", "bv", "--report-only"]) == 0
    assert (tmp_path / "reports/ablations_results_bv.md").read_text() == md
    # bad input: one message naming the flag, nothing written
    (tmp_path / "bad.json").write_text("{}")
    for flag, path in (("--full-metrics", "bad.json"), ("--full-metrics", "none.json")):
        with pytest.raises(SystemExit, match=flag):
            abl.main(["--protocol", "results", flag, path, "--tag", "other"])
    with pytest.raises(SystemExit, match="--tag"):
        abl.main(["--protocol", "results", "--tag", "../x"])
    assert not (tmp_path / "metrics/ablations/other").exists()
