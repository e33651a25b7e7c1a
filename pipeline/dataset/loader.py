"""Streaming torch dataset over one split of ``data/samples.zarr`` (layout: ``schema.py``).

Reads whole shards at a time (a single-sample read of a sharded array costs a shard-index read
per chunk), shuffles within a bounded buffer, and is safe with DataLoader worker processes: every
worker sees the same seeded shard permutation for the epoch and takes a disjoint, strided subset.
Order depends only on (seed, epoch, num_workers), never on timing.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import zarr
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from pipeline.dataset.schema import SAMPLE_ARRAYS, SCENE_ARRAYS, SPLITS
from pipeline.errors import MvpError
from pipeline.geometry import object_in_camera

MODEL_ARRAYS = ("mask", "points", "delta_t", "delta_q", "cam_pose", "obj_pose")


@dataclass(frozen=True)
class StoreInfo:
    """Root attributes the model needs, and the split sizes."""

    n_points: int
    mask_size: int
    shard_size: int
    sizes: dict[str, int]


def open_store(path: Path | str) -> tuple[zarr.Group, StoreInfo]:
    """Open ``samples.zarr`` read-only and check its layout; MvpError naming what is wrong."""
    path = Path(path)
    if not path.exists():
        raise MvpError(f"{path}: no samples store; run `dvc repro samples` (or pass --samples)")
    try:
        root = zarr.open_group(path, mode="r")
    except Exception as err:  # zarr raises several types for a non-store folder
        raise MvpError(
            f"{path}: not a Zarr group ({err}); rebuild it with `dvc repro samples`"
        ) from None
    attrs = dict(root.attrs)
    for key in ("n_points", "mask_size", "shard_size"):
        if key not in attrs:
            raise MvpError(
                f"{path}: root attribute {key!r} missing; rebuild with `dvc repro samples`"
            )
    n_points, mask_size = int(attrs["n_points"]), int(attrs["mask_size"])
    sizes = {}
    for split in SPLITS:
        if split not in root:
            raise MvpError(f"{path}: group {split!r} missing; rebuild with `dvc repro samples`")
        grp = root[split]
        missing = [a for a in SAMPLE_ARRAYS if a not in grp]
        if missing:
            raise MvpError(
                f"{path}/{split}: arrays {missing} missing; rebuild with `dvc repro samples`"
            )
        n = grp["points"].shape[0]
        expect = {"mask": (n, mask_size, mask_size), "points": (n, n_points, 3)}
        expect |= {"delta_t": (n, 3), "delta_q": (n, 4), "cam_pose": (n, 7)}
        for name, shape in expect.items():
            if tuple(grp[name].shape) != shape:
                raise MvpError(
                    f"{path}/{split}/{name}: shape {tuple(grp[name].shape)}, expected {shape} "
                    "from the root attributes n_points/mask_size; rebuild with `dvc repro samples`"
                )
        sizes[split] = n
    if sizes["train"] == 0:
        raise MvpError(f"{path}/train: empty; raise samples.count or lower samples.test_fraction")
    return root, StoreInfo(n_points, mask_size, int(attrs["shard_size"]), sizes)


def read_arrays(path: Path | str, split: str, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Whole arrays of one split (for the small per-sample arrays: poses, labels)."""
    root, _ = open_store(path)
    return {n: np.asarray(root[split][n][:]) for n in names}


def shard_ranges(n: int, shard_size: int) -> list[tuple[int, int]]:
    return [(s, min(s + shard_size, n)) for s in range(0, n, shard_size)]


class SamplesDataset(IterableDataset):
    """Yields one sample at a time as a dict of tensors.

    ``mask`` (1, M, M) float32 in {0, 1}; ``points`` (P, 3) float32 camera frame, metres;
    ``delta_t`` (3,) float32; ``delta_q`` (4,) float32 w-x-y-z; ``cam_q`` (4,) float32, the
    camera's world orientation w-x-y-z (``model.input_frame``); ``obj_rel`` (9,) float32, the
    object's true pose in the camera frame (``model.privileged_pose`` only,
    :func:`pipeline.geometry.object_in_camera`); ``index`` int64 row in the split.  With
    ``scene``: ``scene_dt`` (K, 3) and ``scene_score`` (K,) float32, the sample's candidate
    views and their quality in its own scene (``samples.scene_scores``, a ``model.critic``'s
    targets).

    Args:
        shuffle: permute shards per epoch and shuffle samples inside a buffer of ``buffer`` items.
        seed: the run's seed; the epoch (:meth:`set_epoch`) and worker id key the generators.
        cache: a dict, owned by the caller, that keeps each shard's decoded block after its
            first read (datasets of the same store and split may share one).  A store written
            with ``samples.chunk_size: 1`` (the default until session 23) holds one Zarr chunk
            per sample, and reading a split costs a decode per sample and array: about 2.5 ms a
            sample on a CPU, a sixth of a training epoch, which the cache pays once per run
            instead of once per epoch.  The default's whole-shard chunks cost one decode per
            shard (0.8 s for the default's training split, against 23 s).
            Same items, same order (the shuffle acts on shards and items, not on reads).  In a
            loader worker process the cache lives only as long as the worker.
        only_objects / drop_objects: keep only the rows of these objects (``object_index``
            values), or every row but theirs (``train.holdout_objects``: the network trains
            without some objects and is scored on them).  ``index`` stays the row in the split;
            :attr:`rows` lists the rows kept.
    """

    def __init__(
        self,
        path: Path | str,
        split: str,
        *,
        shuffle: bool,
        buffer: int = 1024,
        seed: int = 0,
        cache: dict | None = None,
        scene: bool = False,
        only_objects: Collection[int] | None = None,
        drop_objects: Collection[int] | None = None,
    ) -> None:
        super().__init__()
        if split not in SPLITS:
            raise MvpError(f"split {split!r}: use one of {SPLITS}")
        if only_objects is not None and drop_objects is not None:
            raise ValueError("SamplesDataset: give only_objects or drop_objects, not both")
        root, self.info = open_store(path)
        n = self.info.sizes[split]
        self.rows = np.arange(n)
        self._keep: np.ndarray | None = None  # (n,) bool where rows are filtered by object
        if only_objects is not None or drop_objects is not None:
            index = np.asarray(root[split]["object_index"][:])
            chosen = np.isin(index, np.asarray(list(only_objects or drop_objects or ()), int))
            self._keep = chosen if only_objects is not None else ~chosen
            self.rows = np.flatnonzero(self._keep)
            if len(self.rows) == 0:
                raise MvpError(
                    f"{path}/{split}: no sample left after the object filter; hold out fewer "
                    "objects (train.holdout_objects)"
                )
        missing = [a for a in SCENE_ARRAYS if scene and a not in root[split]]
        if missing:
            raise MvpError(
                f"{path}/{split}: arrays {missing} missing, which model.critic trains on; make "
                "the samples with samples.scene_scores: true (docs/critic.md) or set "
                "model.critic: false"
            )
        self.scene = scene
        self.path, self.split = Path(path), split
        self.shuffle, self.buffer, self.seed = shuffle, max(1, buffer), seed
        self.epoch = 0
        self.cache = cache

    def __len__(self) -> int:
        return len(self.rows)

    def set_epoch(self, epoch: int) -> None:
        """Call before each epoch (before creating the iterator: workers copy the dataset)."""
        self.epoch = epoch

    def _my_shards(self) -> tuple[list[tuple[int, int]], int]:
        shards = shard_ranges(self.info.sizes[self.split], self.info.shard_size)
        if self.shuffle:
            perm = np.random.default_rng([self.seed, self.epoch]).permutation(len(shards))
            shards = [shards[i] for i in perm]
        w = get_worker_info()
        if w is None:
            return shards, 0
        return shards[w.id :: w.num_workers], w.id + 1

    def _block(self, arrays: dict, s0: int, s1: int) -> dict[str, torch.Tensor]:
        """Rows s0:s1 of the split as the model's tensors (one read per shard)."""
        key = (str(self.path), self.split, s0, s1, self.scene)
        if self.cache is not None and key in self.cache:
            return self.cache[key]
        block = {n: np.asarray(a[s0:s1]) for n, a in arrays.items()}
        rel = object_in_camera(block["cam_pose"], block["obj_pose"]).astype(np.float32)
        out = {
            "mask": torch.from_numpy(block["mask"].astype(np.float32)).unsqueeze(1),
            "points": torch.from_numpy(block["points"].astype(np.float32, copy=False)),
            "delta_t": torch.from_numpy(block["delta_t"].astype(np.float32, copy=False)),
            "delta_q": torch.from_numpy(block["delta_q"].astype(np.float32, copy=False)),
            "cam_q": torch.from_numpy(block["cam_pose"][:, 3:].astype(np.float32)),
            "obj_rel": torch.from_numpy(rel),
        }
        for name in SCENE_ARRAYS if self.scene else ():
            out[name] = torch.from_numpy(block[name].astype(np.float32, copy=False))
        if self.cache is not None:
            self.cache[key] = out
        return out

    def _read(self, shards: list[tuple[int, int]]) -> Iterator[dict[str, torch.Tensor]]:
        grp = zarr.open_group(self.path, mode="r")[self.split]
        arrays = {n: grp[n] for n in MODEL_ARRAYS + (SCENE_ARRAYS if self.scene else ())}
        for s0, s1 in shards:
            b = self._block(arrays, s0, s1)
            mask, points, dt, dq = b["mask"], b["points"], b["delta_t"], b["delta_q"]
            cam_q, obj_rel = b["cam_q"], b["obj_rel"]
            for i in range(s1 - s0):
                if self._keep is not None and not self._keep[s0 + i]:
                    continue
                extra = {name: b[name][i] for name in SCENE_ARRAYS if self.scene}
                yield {
                    **extra,
                    "mask": mask[i],
                    "points": points[i],
                    "delta_t": dt[i],
                    "delta_q": dq[i],
                    "cam_q": cam_q[i],
                    "obj_rel": obj_rel[i],
                    "index": torch.tensor(s0 + i, dtype=torch.long),
                }

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        shards, worker_key = self._my_shards()
        items = self._read(shards)
        if not self.shuffle:
            yield from items
            return
        rng = np.random.default_rng([self.seed, self.epoch, worker_key])
        buf: list[dict[str, torch.Tensor]] = []
        for item in items:
            if len(buf) < self.buffer:
                buf.append(item)
                continue
            j = int(rng.integers(len(buf)))
            buf[j], item = item, buf[j]
            yield item
        for j in rng.permutation(len(buf)):
            yield buf[j]


def make_loader(dataset: SamplesDataset, batch_size: int, num_workers: int = 0) -> DataLoader:
    """Batches of :class:`SamplesDataset` items (dict of stacked tensors)."""
    return DataLoader(
        dataset,
        batch_size=batch_size,
        num_workers=num_workers,
        persistent_workers=False,
    )
