"""The streaming samples loader: coverage, seeded shuffling, worker disjointness, bad stores."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pipeline.dataset import loader as loader_mod
from pipeline.dataset.loader import SamplesDataset, make_loader, open_store, shard_ranges
from pipeline.errors import MvpError
from tests.samples_fixture import write_synthetic_samples


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_synthetic_samples(
        tmp_path_factory.mktemp("s") / "samples.zarr",
        20,
        5,
        n_points=16,
        mask_size=16,
        shard_size=4,
    )


def _indices(ds, **kw) -> list[int]:
    return [int(i) for b in make_loader(ds, 3, **kw) for i in b["index"]]


def test_store_attributes_drive_shapes(store):
    _, info = open_store(store)
    assert (info.n_points, info.mask_size, info.shard_size) == (16, 16, 4)
    assert info.sizes == {"train": 20, "test": 5}
    batch = next(iter(make_loader(SamplesDataset(store, "test", shuffle=False), 5)))
    assert batch["mask"].shape == (5, 1, 16, 16) and batch["mask"].dtype == torch.float32
    assert batch["points"].shape == (5, 16, 3)
    assert batch["delta_t"].shape == (5, 3) and batch["delta_q"].shape == (5, 4)


def test_unshuffled_split_is_in_stored_order_and_matches_the_store(store):
    ds = SamplesDataset(store, "test", shuffle=False)
    assert _indices(ds) == list(range(5))
    import zarr

    pts = np.asarray(zarr.open_group(store, mode="r")["test"]["points"][:])
    got = torch.cat([b["points"] for b in make_loader(ds, 2)]).numpy()
    assert np.array_equal(got, pts)


def test_shuffle_covers_each_sample_once_seeded_per_epoch(store):
    ds = SamplesDataset(store, "train", shuffle=True, buffer=6, seed=3)
    e0 = _indices(ds)
    assert sorted(e0) == list(range(20)) and e0 != list(range(20))
    assert _indices(ds) == e0  # same seed and epoch: same order
    ds.set_epoch(1)
    e1 = _indices(ds)
    assert sorted(e1) == list(range(20)) and e1 != e0
    other = SamplesDataset(store, "train", shuffle=True, buffer=6, seed=4)
    assert _indices(other) != e0


def _spy_reads(monkeypatch) -> list:
    """From now on, record every slice the loader reads from the store's train arrays."""
    calls = []
    real = loader_mod.zarr.open_group

    class Spy:
        def __init__(self, arr):
            self.arr = arr

        def __getitem__(self, key):
            calls.append(key)
            return self.arr[key]

    def open_group(*a, **k):
        g = real(*a, **k)
        return {"train": {n: Spy(g["train"][n]) for n in loader_mod.MODEL_ARRAYS}}

    monkeypatch.setattr(loader_mod.zarr, "open_group", open_group)
    return calls


def test_reads_whole_shards(store, monkeypatch):
    ds = SamplesDataset(store, "train", shuffle=True, buffer=4)
    calls = _spy_reads(monkeypatch)
    list(iter(ds))
    assert sorted({(k.start, k.stop) for k in calls}) == shard_ranges(20, 4)
    assert len(calls) == 5 * len(loader_mod.MODEL_ARRAYS)


def test_block_cache_reads_each_shard_once_and_changes_no_item(store, monkeypatch):
    def epochs(ds):
        out = []
        for e in range(3):
            ds.set_epoch(e)
            out.append([{k: v.clone() for k, v in b.items()} for b in make_loader(ds, 3)])
        return out

    plain = epochs(SamplesDataset(store, "train", shuffle=True, buffer=6, seed=3))
    blocks: dict = {}
    ds = SamplesDataset(store, "train", shuffle=True, buffer=6, seed=3, cache=blocks)
    in_order = SamplesDataset(store, "train", shuffle=False, cache=blocks)
    calls = _spy_reads(monkeypatch)
    cached = epochs(ds)
    assert len(calls) == 5 * len(loader_mod.MODEL_ARRAYS)  # 5 shards, read in epoch 0 only
    assert len(blocks) == 5
    for ep_plain, ep_cached in zip(plain, cached, strict=True):
        for a, b in zip(ep_plain, ep_cached, strict=True):
            assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # a dataset in stored order shares the cache: no read at all
    assert [int(b["index"]) for b in in_order] == list(range(20))
    assert len(calls) == 5 * len(loader_mod.MODEL_ARRAYS)


def test_workers_take_disjoint_shards(store):
    ds = SamplesDataset(store, "train", shuffle=True, buffer=4, seed=0)
    got = _indices(ds, num_workers=2)
    assert sorted(got) == list(range(20))
    assert _indices(ds, num_workers=2) == got


def test_bad_stores_raise_one_clear_error(tmp_path, store):
    with pytest.raises(MvpError, match="no samples store"):
        open_store(tmp_path / "nope.zarr")
    import shutil

    broken = tmp_path / "broken.zarr"
    shutil.copytree(store, broken)
    meta = broken / "zarr.json"
    doc = json.loads(meta.read_text())
    doc["attributes"]["n_points"] = 99
    meta.write_text(json.dumps(doc))
    with pytest.raises(MvpError, match=r"points: shape .* expected"):
        open_store(broken)
    del doc["attributes"]["mask_size"]
    meta.write_text(json.dumps(doc))
    with pytest.raises(MvpError, match="'mask_size' missing"):
        open_store(broken)
    doc["attributes"].update(n_points=16, mask_size=16)
    meta.write_text(json.dumps(doc))
    shutil.rmtree(broken / "test")
    with pytest.raises(MvpError, match="group 'test' missing"):
        open_store(broken)


def _objects(store, split: str) -> np.ndarray:
    from pipeline.dataset.loader import read_arrays

    return read_arrays(store, split, ("object_index",))["object_index"]


def test_object_filter_keeps_or_drops_one_objects_rows(store):
    """``train.holdout_objects``' filter: only_objects yields exactly those objects' rows (their
    split indices, in stored order; shuffled, the same set once each), drop_objects the rest."""
    obj = _objects(store, "train")
    k = int(obj[0])
    only = SamplesDataset(store, "train", shuffle=False, only_objects=[k])
    rest = SamplesDataset(store, "train", shuffle=False, drop_objects=[k])
    assert _indices(only) == list(np.flatnonzero(obj == k)) == list(only.rows)
    assert _indices(rest) == list(np.flatnonzero(obj != k)) == list(rest.rows)
    assert len(only) + len(rest) == len(obj) and 0 < len(only) < len(obj)
    shuffled = SamplesDataset(store, "train", shuffle=True, buffer=3, drop_objects=[k])
    assert sorted(_indices(shuffled)) == _indices(rest)
    batch = next(iter(make_loader(only, 64)))
    whole = next(iter(make_loader(SamplesDataset(store, "train", shuffle=False), 64)))
    assert torch.equal(batch["points"], whole["points"][only.rows])
    with pytest.raises(ValueError, match="not both"):
        SamplesDataset(store, "train", shuffle=False, only_objects=[k], drop_objects=[k])
    with pytest.raises(MvpError, match="train.holdout_objects"):
        SamplesDataset(store, "train", shuffle=False, drop_objects=np.unique(obj).tolist())
