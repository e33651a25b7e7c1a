"""Inference: real-frame preprocessing, checkpoint loading and prediction.

Preprocessing (paper §III-B) lives in :mod:`pipeline.dataset.preprocess`, which the samples
stage uses too: :func:`preprocess` here only adds depth back-projection for real cameras and
calls the same :func:`preprocess_observation` without dropout.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline import geometry
from pipeline.config import ModelConfig, TrainConfig
from pipeline.dataset.preprocess import (  # noqa: F401  (re-exported: one preprocessing path)
    preprocess_observation,
    resize_mask,
    sample_points,
)
from pipeline.errors import MvpError
from pipeline.model.mvpnet import MVPNet, build_model
from pipeline.sim.camera import backproject

CHECKPOINT_FORMAT = 1


# --- preprocessing ---------------------------------------------------------------------------


def preprocess(
    mask: np.ndarray,
    *,
    points: np.ndarray | None = None,
    depth: np.ndarray | None = None,
    intrinsics: tuple[float, float, float, float] | None = None,
    n_points: int,
    mask_size: int,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Inference preprocessing: give ``points`` (N, 3) camera frame, or ``depth`` (H, W) metres
    with ``intrinsics`` (fx, fy, cx, cy); no dropout.  Returns (mask (M, M) u1, points (P, 3) f4).
    """
    if (points is None) == (depth is None):
        raise MvpError("preprocess: give exactly one of points or depth (+ intrinsics)")
    m = np.asarray(mask, dtype=bool)
    if depth is not None:
        if intrinsics is None:
            raise MvpError("preprocess: depth needs the camera intrinsics (fx, fy, cx, cy)")
        if not m.any():
            raise MvpError(
                "mask: empty (no target pixel); check the segmentation of the target object"
            )
        points = backproject(depth, intrinsics, m)
    rng = rng if rng is not None else np.random.default_rng(0)
    return preprocess_observation(m, points, n_points, mask_size, rng, 0.0)


# --- observation files (the one place these formats are read) --------------------------------


def read_depth(path: Path | str) -> np.ndarray:
    """A depth image -> (H, W) float64 metres (0 = no reading).

    ``.npy``: metres, float.  ``.png``: 16-bit unsigned millimetres (RealSense convention).
    """
    path = Path(path)
    if path.suffix.lower() == ".npy":
        try:
            d = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise MvpError(f"--depth {path}: not a readable .npy array ({err})") from None
        d = np.asarray(d, dtype=np.float64)
    elif path.suffix.lower() == ".png":
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(path) as im:
                raw = np.asarray(im)
        except (OSError, UnidentifiedImageError) as err:
            raise MvpError(f"--depth {path}: not a readable PNG ({err})") from None
        if raw.ndim != 2 or raw.dtype not in (np.uint16, np.int32):
            raise MvpError(
                f"--depth {path}: expected a single-channel 16-bit PNG in millimetres, got "
                f"{raw.dtype} with shape {raw.shape}; save depth as uint16 mm or as .npy metres"
            )
        d = raw.astype(np.float64) / 1000.0
    else:
        raise MvpError(f"--depth {path}: use a 16-bit PNG (mm) or a .npy file (metres)")
    if d.ndim != 2:
        raise MvpError(f"--depth {path}: expected an (H, W) image, got shape {d.shape}")
    return d


def read_mask(path: Path | str) -> np.ndarray:
    """A mask PNG -> (H, W) bool (any non-zero channel = target)."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with Image.open(path) as im:
            raw = np.asarray(im)
    except (OSError, UnidentifiedImageError) as err:
        raise MvpError(f"--mask {path}: not a readable image ({err})") from None
    m = raw != 0
    return m.any(axis=-1) if m.ndim == 3 else m


# --- checkpoints -----------------------------------------------------------------------------


def stored_model_config(cfg: ModelConfig) -> dict[str, Any]:
    """The model config as checkpoints and params hashes store it: ``privileged_pose`` and
    ``critic`` only when set, so checkpoints written before the keys existed read as what they
    are (neither privileged nor a critic) and a retrain of the same params writes the same bytes
    as before."""
    out = cfg.model_dump(mode="json")
    for key in ("privileged_pose", "critic"):  # keys added later, stored only when set
        if not out[key]:
            del out[key]
    return out


def params_hash(cfg_model: ModelConfig, cfg_train: TrainConfig) -> str:
    """sha256 of the canonical JSON of the model and train params that made a checkpoint.

    A null ``train.seed`` (the global seed's training, as before the field existed) is left out,
    so those checkpoints keep their hash; the global seed itself is never part of it.  So is
    ``train.critic_weight`` for a model without ``model.critic``, which never reads it, and a
    zero ``train.holdout_objects`` (training on every object, as before the field existed)."""
    exclude = set() if cfg_train.seed is not None else {"seed"}
    if cfg_train.holdout_objects == 0:
        exclude.add("holdout_objects")
    if not cfg_model.critic:
        exclude.add("critic_weight")
    train = cfg_train.model_dump(mode="json", exclude=exclude or None)
    blob = json.dumps(
        {"model": stored_model_config(cfg_model), "train": train},
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(blob.encode()).hexdigest()


@dataclass(frozen=True)
class LoadedModel:
    """A trained MVPNet in eval mode (:meth:`MVPNet.for_inference`), or an ensemble of several
    (:class:`pipeline.model.ensemble.Ensemble`, the same interface), with what inference needs
    to prepare its inputs.  ``decision``: the same network traced for batch-1 decisions
    (:mod:`pipeline.model.traced`), which :func:`predict` runs; None where it could not be
    traced (``predict`` then runs ``net``)."""

    net: MVPNet
    cfg: ModelConfig
    n_points: int
    mask_size: int
    params_hash: str
    decision: Callable[..., tuple[torch.Tensor, torch.Tensor]] | None = None
    #: a routed checkpoint's wall network (``mvp route``, docs/wall_policy.md): the relook asks
    #: it wherever this (the primary) network's raw prediction leaves the admissible region for
    #: one of the reasons in ``route_on`` (:data:`ROUTE_REASONS`)
    wall: LoadedModel | None = None
    route_on: tuple[str, ...] = ()
    #: the network whose raw prediction makes that test instead of the primary's (``--test``)
    route_test: LoadedModel | None = None


def checkpoint_payload(
    net: MVPNet, cfg: ModelConfig, n_points: int, mask_size: int, phash: str
) -> dict[str, Any]:
    return {
        "format": CHECKPOINT_FORMAT,
        "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "model_config": stored_model_config(cfg),
        "n_points": int(n_points),
        "mask_size": int(mask_size),
        "params_hash": phash,
    }


def _read_checkpoint(path: Path) -> dict[str, Any]:
    """The checkpoint dict at ``path`` (one network's or an ensemble's), or one clear error."""
    if not path.is_file():
        raise MvpError(f"{path}: no checkpoint; run `dvc repro train` or pass --checkpoint")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a corrupt or foreign file
        first = str(err).strip().splitlines()[0][:120] if str(err).strip() else type(err).__name__
        raise MvpError(
            f"{path}: not an MVPNet checkpoint ({first}); retrain with `dvc repro train`"
        ) from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise MvpError(f"{path}: not an MVPNet checkpoint (format {CHECKPOINT_FORMAT}); retrain it")
    return ck


def _network(path: Path, cfg: ModelConfig, state_dict: dict[str, torch.Tensor]) -> MVPNet:
    """A network of ``cfg`` with the stored weights, in eval mode."""
    # the weights come from the checkpoint: do not re-read a backbone file at load time
    net = build_model(cfg.model_copy(update={"backbone_checkpoint": None}))
    try:
        net.load_state_dict(state_dict)
    except RuntimeError as err:
        raise MvpError(
            f"{path}: weights do not fit the stored model config ({err}); retrain it"
        ) from None
    return net.eval()


def ensemble_payload(paths: Sequence[Path | str]) -> dict[str, Any]:
    """One checkpoint of the networks at ``paths`` answering as their mean
    (:class:`pipeline.model.ensemble.Ensemble`, docs/ensemble.md).  The members must share the
    model config and the input sizes, and differ in their training (``params_hash``); an
    ensemble among ``paths`` joins with its members."""
    paths = [Path(p) for p in paths]
    if len(paths) < 2:
        raise MvpError(
            "ensemble: give at least two member checkpoints (--member A.pt --member B.pt)"
        )
    cks = [_read_checkpoint(p) for p in paths]
    ref = cks[0]
    for p, ck in zip(paths[1:], cks[1:], strict=True):
        for key in ("model_config", "n_points", "mask_size"):
            if ck[key] != ref[key]:
                raise MvpError(
                    f"{p}: its {key} {ck[key]!r} differs from {paths[0]}'s {ref[key]!r}; an "
                    "ensemble's members share one model config and input size"
                )
    members: list[dict[str, Any]] = []
    seen: dict[str, Path] = {}
    for p, ck in zip(paths, cks, strict=True):
        for sub in ck.get("members") or [ck]:
            h = str(sub["params_hash"])
            if h in seen:
                raise MvpError(
                    f"{p}: trained with the same params as {seen[h]} (params_hash {h[:12]}), so "
                    "it is the same network; retrain one with another train.seed"
                )
            seen[h] = p
            members.append({"state_dict": sub["state_dict"], "params_hash": h})
    blob = "ensemble:" + ",".join(m["params_hash"] for m in members)
    return {
        "format": CHECKPOINT_FORMAT,
        "members": members,
        "model_config": ref["model_config"],
        "n_points": int(ref["n_points"]),
        "mask_size": int(ref["mask_size"]),
        "params_hash": hashlib.sha256(blob.encode()).hexdigest(),
    }


def _weights_digest(ck: dict[str, Any]) -> str:
    """sha256 of a checkpoint's weights (each member's, in order, for an ensemble)."""
    h = hashlib.sha256()
    for sub in ck.get("members") or [ck]:
        for name, t in sorted(sub["state_dict"].items()):
            h.update(name.encode())
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


#: the reasons a routed checkpoint hands over on by default: the only ones by which a wall pose's
#: label leaves the region (yaw turns the optimum about the vertical through the object, which
#: keeps its elevation and distance; docs/wall_policy.md)
WALL_REASONS = ("azimuth", "sight_line")
#: pipeline.evaluation.relook.CLAMP_REASONS, which this module cannot import (tests/test_wall_policy.py)
ROUTE_REASONS = ("non_finite", "azimuth", "elevation", "distance", "sight_line")


def routed_payload(
    primary: Path | str,
    wall: Path | str,
    on: Sequence[str] = WALL_REASONS,
    test: Path | str | None = None,
) -> dict[str, Any]:
    """One checkpoint of a primary network and a wall network (docs/wall_policy.md): the relook
    runs the primary and, wherever its raw prediction leaves the admissible region for one of
    the reasons ``on``, answers with the wall network's prediction instead.  With ``test``, a
    third network's raw prediction makes that test and the primary answers wherever it passes
    (the primary then need not learn the wall poses).  All must share the model config and input
    sizes (one preprocessed observation feeds them) and differ in their weights; any may be an
    ensemble, none a routed checkpoint itself."""
    on = tuple(dict.fromkeys(on))
    bad = [r for r in on if r not in ROUTE_REASONS]
    if bad or not on:
        raise MvpError(
            f"route: --on {','.join(on)!r}: name one or more of {', '.join(ROUTE_REASONS)}"
        )
    paths = [Path(primary), Path(wall)] + ([] if test is None else [Path(test)])
    cks = [_read_checkpoint(p) for p in paths]
    for p, ck in zip(paths, cks, strict=True):
        if "routed" in ck:
            raise MvpError(f"{p}: already a routed checkpoint; route plain checkpoints")
    for p, ck in zip(paths[1:], cks[1:], strict=True):
        for key in ("model_config", "n_points", "mask_size"):
            if ck[key] != cks[0][key]:
                raise MvpError(
                    f"{p}: its {key} {ck[key]!r} differs from {paths[0]}'s {cks[0][key]!r}; a "
                    "routed checkpoint's networks share one model config and input size"
                )
    # params_hash covers the model and train configs, not the samples: the networks usually
    # share it (one recipe, several stores), so their weights tell them apart
    digests = [_weights_digest(ck) for ck in cks]
    for i in range(1, len(paths)):
        for j in range(i):
            if digests[i] == digests[j]:
                raise MvpError(
                    f"{paths[i]}: the same weights as {paths[j]}, so it is the same network; "
                    "train the wall network on a wall-pose store (docs/wall_policy.md)"
                )
    pairs = zip(cks, digests, strict=True)
    blob = "routed:" + ",".join(f"{ck['params_hash']}:{d}" for ck, d in pairs) + ":" + ",".join(on)
    routed: dict[str, Any] = {"primary": cks[0], "wall": cks[1], "on": list(on)}
    if test is not None:
        routed["test"] = cks[2]
    return {
        "format": CHECKPOINT_FORMAT,
        "routed": routed,
        "model_config": cks[0]["model_config"],
        "n_points": int(cks[0]["n_points"]),
        "mask_size": int(cks[0]["mask_size"]),
        "params_hash": hashlib.sha256(blob.encode()).hexdigest(),
    }


def load_model(
    checkpoint: Path | str, expected_cfg: ModelConfig | None = None, trace: bool = True
) -> LoadedModel:
    """Load ``models/mvpnet.pt`` (one network, an ensemble from ``mvp ensemble`` or a routed
    pair from ``mvp route``); with ``expected_cfg``, refuse a checkpoint of another config.
    ``trace``: also trace the network for batch-1 decisions (:func:`trace_for_decisions`)."""
    path = Path(checkpoint)
    ck = _read_checkpoint(path)
    cfg = ModelConfig.model_validate(ck["model_config"])
    if expected_cfg is not None and cfg != expected_cfg:
        want = expected_cfg.model_dump(mode="json")
        diff = [
            f"model.{k}: checkpoint {v!r}, params {want[k]!r}"
            for k, v in cfg.model_dump(mode="json").items()
            if want.get(k) != v
        ]
        raise MvpError(
            f"{path}: trained with another model config ({'; '.join(diff)}); retrain with "
            "`dvc repro train` or use the params that made it"
        )
    if "routed" in ck:  # the primary's fields, its wall network beside them
        primary = _loaded(path, ck["routed"]["primary"], cfg, trace)
        wall = _loaded(path, ck["routed"]["wall"], cfg, trace)
        test = ck["routed"].get("test")
        # written before --on existed (session 50's first runs): on every reason
        on = tuple(ck["routed"].get("on", ROUTE_REASONS))
        return dataclasses.replace(
            primary,
            params_hash=str(ck["params_hash"]),
            wall=wall,
            route_on=on,
            route_test=None if test is None else _loaded(path, test, cfg, trace),
        )
    return _loaded(path, ck, cfg, trace)


def _loaded(path: Path, ck: dict[str, Any], cfg: ModelConfig, trace: bool) -> LoadedModel:
    """One network's or an ensemble's checkpoint dict ``ck`` as a :class:`LoadedModel`."""
    if "members" in ck:
        from pipeline.model.ensemble import Ensemble

        members = [_network(path, cfg, m["state_dict"]) for m in ck["members"]]
        net = Ensemble(members).for_inference()
    else:  # BatchNorm folded: decisions only, never trained on
        net = _network(path, cfg, ck["state_dict"]).for_inference()
    n_points, mask_size = int(ck["n_points"]), int(ck["mask_size"])
    decision = trace_for_decisions(net, cfg, n_points, mask_size, str(path)) if trace else None
    return LoadedModel(net, cfg, n_points, mask_size, str(ck["params_hash"]), decision)


def trace_for_decisions(
    net: MVPNet, cfg: ModelConfig, n_points: int, mask_size: int, name: str = "model"
) -> Callable[..., tuple[torch.Tensor, torch.Tensor]] | None:
    """``net`` as one frozen TorchScript graph for batch-1 decisions
    (:func:`pipeline.model.traced.trace_decision`: the same outputs, checked; the default
    forward 8.8 against 11.8 ms on an AVX2 EPYC), or None with a warning where it cannot be
    traced or the trace disagrees with it."""
    from pipeline.model.traced import trace_decision

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as a decision runs (forward_one); the checks warm that path up
    try:
        return trace_decision(net, mask_size, n_points, cfg.needs_pose, cfg.privileged_pose)
    except Exception as err:  # TraceMismatch, or a torch without TorchScript: decide eagerly
        warnings.warn(
            f"{name}: decisions run the eager network, slower, with the same outputs "
            f"(tracing it failed: {type(err).__name__}: {err})",
            stacklevel=2,
        )
        return None
    finally:
        torch.set_num_threads(threads)


# --- prediction ------------------------------------------------------------------------------


@torch.no_grad()
def forward_one(
    net,
    mask: torch.Tensor,
    points: torch.Tensor,
    cam_q: torch.Tensor | None = None,
    obj_rel: torch.Tensor | None = None,
):
    """``net(mask, points, cam_q, obj_rel)`` for a batch of one, on one intra-op thread.

    A batch-1 forward's ops are too small to split: on 2 cores torch's default of two threads
    made a decision 4-6x slower whenever the other core was busy (0.43 s vs 0.07 s, measured
    inside the evaluation stage), and was no faster on an idle one."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return net(mask, points, cam_q, obj_rel)
    finally:
        torch.set_num_threads(threads)


def decision_inputs(
    model: LoadedModel,
    mask: np.ndarray,
    points: np.ndarray,
    cam_q: np.ndarray | None = None,
    obj_rel: np.ndarray | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """:func:`predict`'s inputs, checked, as batch-1 tensors (mask, points, cam_q, obj_rel)."""
    rel = None
    if model.cfg.privileged_pose:
        r = None if obj_rel is None else np.asarray(obj_rel, dtype=np.float64).reshape(-1)
        if r is None or r.shape != (9,) or not np.isfinite(r).all():
            raise MvpError(
                "predict: this checkpoint is the privileged ceiling (model.privileged_pose) and "
                "needs the object's true pose; pass --obj-pose x y z qw qx qy qz with --cam-pose"
            )
        rel = torch.from_numpy(r.astype(np.float32))[None]  # (1, 9)
    q = None
    if model.cfg.needs_pose:
        if cam_q is None:
            raise MvpError(
                f"predict: this checkpoint sees the cloud in the {model.cfg.input_frame!r} frame "
                "(model.input_frame) and needs the camera's pose; pass --cam-pose x y z qw qx qy qz"
            )
        cq = np.asarray(cam_q, dtype=np.float64).reshape(-1)
        if cq.shape != (4,) or not np.isfinite(cq).all() or np.linalg.norm(cq) < 1e-9:
            raise MvpError(
                f"cam_pose: expected a rotation quaternion qw qx qy qz, got {cq.tolist()}"
            )
        q = torch.from_numpy((cq / np.linalg.norm(cq)).astype(np.float32))[None]  # (1, 4)
    mask = np.asarray(mask)
    points = np.asarray(points, dtype=np.float32)
    if mask.shape != (model.mask_size, model.mask_size) or points.shape != (model.n_points, 3):
        raise MvpError(
            f"predict: inputs {mask.shape} / {points.shape} do not match the checkpoint's "
            f"mask_size {model.mask_size} / n_points {model.n_points}; run preprocess() first"
        )
    m = torch.from_numpy(mask.astype(np.float32))[None, None]  # (1, 1, M, M)
    p = torch.from_numpy(points)[None]  # (1, P, 3)
    return m, p, q, rel


@torch.no_grad()
def predict(
    model: LoadedModel,
    mask: np.ndarray,
    points: np.ndarray,
    cam_q: np.ndarray | None = None,
    obj_rel: np.ndarray | None = None,
    member: str | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Preprocessed inputs (mask (M, M), points (P, 3) camera frame) -> Δt (3,) m, Δq (4,) w>=0,
    both in the camera frame.  ``member``: with a routed checkpoint (``model.wall``), the network
    that runs: ``primary``, ``wall`` or ``test``; which one answers depends on the admissible
    region (:func:`pipeline.evaluation.relook.predict_relook`), so it must be named.  ``cam_q`` (4,): the camera's world orientation w-x-y-z, which a
    checkpoint whose ``model.input_frame`` is not ``camera`` needs (ignored otherwise).
    ``obj_rel`` (9,): the object's true pose in the camera frame
    (:func:`pipeline.geometry.object_in_camera`), which only the privileged ceiling
    (``model.privileged_pose``) needs."""
    if model.wall is not None:
        members = {
            "primary": dataclasses.replace(model, wall=None, route_test=None),
            "wall": model.wall,
            "test": model.route_test,
        }
        if members.get(member or "") is None:
            raise MvpError(
                "predict: this is a routed checkpoint (mvp route): its wall network answers "
                "where a prediction leaves the admissible region, which only the evaluation "
                "knows (mvp evaluate / mvp results); name member='primary', 'wall'"
                + (" or 'test'" if model.route_test is not None else "")
            )
        model = members[member]
    m, p, q, rel = decision_inputs(model, mask, points, cam_q, obj_rel)
    dt, dq = forward_one(model.decision or model.net, m, p, q, rel)
    dq = geometry.canonical_quat(dq[0].double().numpy())
    return dt[0].double().numpy(), dq / np.linalg.norm(dq)


@torch.no_grad()
def critic_scores(
    model: LoadedModel,
    mask: np.ndarray,
    points: np.ndarray,
    cam_q: np.ndarray | None,
    views: np.ndarray,
    obj_rel: np.ndarray | None = None,
) -> np.ndarray:
    """A ``model.critic`` checkpoint's scores (K,) for candidate positions ``views`` (K, 3), given
    as Eq. 2's Δt in the current camera frame (metres); higher is better (docs/critic.md).  One
    eager batch-1 encoding on one thread, as :func:`forward_one`."""
    if model.net.critic_head is None:
        raise MvpError(
            "critic: this checkpoint has no critic head; train one with model.critic: true on "
            "samples made with samples.scene_scores: true (docs/critic.md)"
        )
    v = np.asarray(views, dtype=np.float32)
    if v.ndim != 2 or v.shape[1] != 3 or not len(v) or not np.isfinite(v).all():
        raise MvpError(f"critic: expected (K, 3) finite candidate offsets, got shape {v.shape}")
    m, p, q, rel = decision_inputs(model, mask, points, cam_q, obj_rel)
    views_t = torch.from_numpy(v)[None]  # (1, K, 3)
    _, _, s = forward_one(lambda *x: model.net.forward_critic(*x, views_t), m, p, q, rel)
    return s[0].double().numpy()


def target_pose(cam_pose7: np.ndarray, dt: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Current camera pose (7,) world, OpenCV + ΔT -> the target camera pose (7,) (Eq. 2 inverted)."""
    cam = np.asarray(cam_pose7, dtype=np.float64)
    if cam.shape != (7,) or not np.isfinite(cam).all():
        raise MvpError(f"cam_pose: expected 7 finite numbers x y z qw qx qy qz, got {cam.tolist()}")
    if np.linalg.norm(cam[3:]) < 1e-9:
        raise MvpError("cam_pose: the quaternion part is zero; give qw qx qy qz of a rotation")
    t, q = geometry.apply_delta(cam[:3], cam[3:] / np.linalg.norm(cam[3:]), dt, dq)
    return np.concatenate([t, q])
