"""Training of MVPNet (paper §IV-B) with DVCLive logging and two reference predictors.

AdamW (``train.weight_decay``), ``train.lr`` for the network and ``train.backbone_lr`` for the
mask ResNet, StepLR(``train.step_size``, ``train.gamma``), loss of paper Eq. 3.  Seeded and
deterministic on CPU: model init, dropout and data order come from ``seed`` only, and the global
torch RNG state is restored afterwards.

Reference predictors, reported beside the model on the test split (a model that does not beat
them has not learned anything from the observation):

* ``mean_delta``: the training-mean ΔT (mean Δt, chordal-mean Δq).
* ``centroid_offset``: the mean world-frame offset from the object centre to t_best over the
  training set (= mean R(q_obj)·p_cam^obj; the object's yaw is unknown at test time) placed at
  the observed cloud's centroid, looking back at the centroid with no roll, as Δt, Δq (Eq. 2).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from dvclive import Live
from tqdm.auto import tqdm

from pipeline import geometry
from pipeline.config import ModelConfig, TrainConfig
from pipeline.dataset.loader import SamplesDataset, make_loader, open_store, read_arrays
from pipeline.errors import MvpError
from pipeline.inference import checkpoint_payload, params_hash
from pipeline.io import atomic_file, write_json
from pipeline.model.loss import critic_loss, mvp_loss
from pipeline.model.mvpnet import MVPNet, build_model
from pipeline.rng import Stream, item_rng


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise MvpError("train.device=cuda but no CUDA device is visible; use 'cpu' or 'auto'")
    return torch.device(name)


@contextlib.contextmanager
def deterministic(device: torch.device) -> Iterator[None]:
    """Deterministic kernels on CPU for the duration (restored afterwards)."""
    before = torch.are_deterministic_algorithms_enabled()
    if device.type == "cpu":
        torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before)


def make_optimizer(net: MVPNet, cfg: TrainConfig) -> torch.optim.Optimizer:
    """AdamW with two parameter groups: the mask backbone (``backbone_lr``) and the rest (``lr``).

    torch's fused AdamW (one kernel over all parameters; on a CPU ~5x faster than the default
    per-parameter loop, the same update up to float rounding) where the parameters' device has
    it."""
    backbone = net.backbone_parameters()
    ids = {id(p) for p in backbone}
    rest = [p for p in net.parameters() if id(p) not in ids]
    groups: list[dict[str, Any]] = [{"params": rest, "lr": cfg.lr}]
    if backbone:
        lr_b = cfg.lr if cfg.backbone_lr is None else cfg.backbone_lr
        groups.append({"params": backbone, "lr": lr_b})
    fused = all(p.device.type in ("cpu", "cuda") for p in net.parameters())
    return torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay, fused=fused)


# --- metrics ---------------------------------------------------------------------------------


def pose_errors(
    dt_hat: np.ndarray, dq_hat: np.ndarray, dt: np.ndarray, dq: np.ndarray
) -> dict[str, float]:
    """Mean translation error (cm, L2 of Δt) and rotation error (deg, geodesic, sign-invariant)."""
    t_err = np.linalg.norm(np.asarray(dt_hat) - np.asarray(dt), axis=-1)
    r_err = geometry.quat_angle(
        np.asarray(dq_hat, dtype=np.float64), np.asarray(dq, dtype=np.float64)
    )
    return {
        "trans_err_cm": float(100 * t_err.mean()),
        "rot_err_deg": float(np.degrees(r_err).mean()),
    }


def mean_quaternion(q: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of unit quaternions (Markley 2007): principal eigenvector of Σ q qᵀ."""
    q = np.asarray(q, dtype=np.float64)
    _, vecs = np.linalg.eigh(q.T @ q)
    return geometry.canonical_quat(vecs[:, -1])


def reference_predictions(
    samples_path: Path | str,
    train_rows: np.ndarray | None = None,
    target: tuple[str, np.ndarray | None] = ("test", None),
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Reference predictors' (Δt (N, 3), Δq (N, 4)) on the test split.

    ``mean_delta``: the training-mean ΔT.  ``centroid_offset``: the mean training offset object
    centre -> t_best (world frame, Eq. 1) placed at the observed cloud's centroid; it uses the
    test camera's world pose, which the network never sees.  ``centroid_offset_camera``: the same
    rule in the camera frame only (the network's information).  ``train_rows``: the training
    rows the means are taken over (None = all); ``target``: (split, rows or None) predicted, the
    test split by default (``train.holdout_objects`` predicts the held-out objects' rows).
    """
    pick = slice(None) if train_rows is None else train_rows
    split, rows = target
    at = slice(None) if rows is None else rows
    tr = read_arrays(samples_path, "train", ("delta_t", "delta_q", "obj_pose", "p_cam_obj"))
    tr = {k: v[pick] for k, v in tr.items()}
    te = {k: v[at] for k, v in read_arrays(samples_path, split, ("points", "cam_pose")).items()}
    n = len(te["cam_pose"])
    mean_dt = tr["delta_t"].astype(np.float64).mean(axis=0)
    mean_dq = mean_quaternion(tr["delta_q"])
    # world-frame offset object centre -> t_best (Eq. 1 without t_obj), averaged over training
    R_obj = geometry.quat_to_matrix(tr["obj_pose"][:, 3:])  # (N, 3, 3)
    offset = np.einsum("nij,nj->ni", R_obj, tr["p_cam_obj"]).mean(axis=0)  # (3,)
    dts, dqs = np.zeros((n, 3)), np.zeros((n, 4))
    for i in range(n):
        t_cam, q_cam = te["cam_pose"][i, :3], te["cam_pose"][i, 3:]
        centroid_cam = te["points"][i].astype(np.float64).mean(axis=0)
        centroid = geometry.transform_points(centroid_cam, t_cam, geometry.quat_to_matrix(q_cam))
        t_best = centroid + offset
        dts[i], dqs[i] = geometry.delta_pose(
            t_cam, q_cam, t_best, geometry.target_orientation(t_best, centroid)
        )
    # the same rule from the camera frame alone (what the network sees): mean training offset
    # centroid -> t_best in camera coordinates, looking back at the centroid with camera -y up
    tr_pts = read_arrays(samples_path, "train", ("points",))["points"][pick]
    cam_offset = (tr["delta_t"].astype(np.float64) - tr_pts.astype(np.float64).mean(axis=1)).mean(0)
    c_te = te["points"].astype(np.float64).mean(axis=1)  # (N, 3)
    dts_cam = c_te + cam_offset
    up_cam = np.array([0.0, -1.0, 0.0])
    dqs_cam = np.stack(
        [geometry.matrix_to_quat(geometry.look_at(dts_cam[i], c_te[i], up_cam)) for i in range(n)]
    )
    return {
        "mean_delta": (np.tile(mean_dt, (n, 1)), np.tile(mean_dq, (n, 1))),
        "centroid_offset": (dts, dqs),
        "centroid_offset_camera": (dts_cam, dqs_cam),
    }


# --- loops -----------------------------------------------------------------------------------


def _to(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device) for k, v in batch.items()}


def model_inputs(
    net: MVPNet, b: dict[str, torch.Tensor]
) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor | None, torch.Tensor | None]:
    """(mask (B, 1, M, M) or None, points (B, P, 3) or None, cam_q (B, 4) or None, obj_rel
    (B, 9) or None) of a loader batch: the inputs of the modalities ``net`` was built with
    (``model.modalities``), the camera's orientation when its ``model.input_frame`` needs it and
    the object's true pose for the privileged ceiling (``model.privileged_pose``)."""
    return (
        b["mask"] if net.cfg.use_mask else None,
        b["points"] if net.cfg.use_points else None,
        b["cam_q"] if net.cfg.needs_pose else None,
        b["obj_rel"] if net.cfg.privileged_pose else None,
    )


def train_epoch(
    net: MVPNet,
    loader,
    opt: torch.optim.Optimizer,
    lambda_rot: float,
    device,
    critic: tuple[float, float] | None = None,
) -> dict[str, float]:
    """One epoch; ``critic`` (weight, scale²) adds a ``model.critic`` head's loss
    (:func:`pipeline.model.loss.critic_loss`)."""
    net.train()
    sums: dict[str, float] = {}
    n = 0
    for batch in loader:
        if len(batch["delta_t"]) == 1 and loader.batch_size != 1:
            # a split's (or a loader worker's) last batch of one sample: BatchNorm has no
            # statistics for it and training would stop; it is left out of this epoch
            continue
        b = _to(batch, device)
        if critic is None:
            dt, dq = net(*model_inputs(net, b))
        else:
            dt, dq, s_hat = net.forward_critic(*model_inputs(net, b), b["scene_dt"])
        loss, parts = mvp_loss(dt, dq, b["delta_t"], b["delta_q"], lambda_rot)
        if critic is not None:
            lc = critic_loss(s_hat, b["scene_score"], critic[1])
            loss = loss + critic[0] * lc
            parts = {**parts, "loss": float(loss.detach()), "loss_critic": float(lc.detach())}
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        k = len(b["delta_t"])
        n += k
        for key, v in parts.items():
            sums[key] = sums.get(key, 0.0) + v * k
    return {k: v / max(n, 1) for k, v in sums.items()}


@torch.no_grad()
def predict_split(net: MVPNet, loader, device, scores: bool = False) -> tuple[np.ndarray, ...]:
    """(Δt̂, Δq̂, Δt, Δq) over a split in its stored order; with ``scores`` (a ``model.critic``
    model), also (the critic's scores (N, K), the scene's scores (N, K)) from the same passes."""
    net.eval()
    out: list[list[np.ndarray]] = [[] for _ in range(6 if scores else 4)]
    for batch in loader:
        b = _to(batch, device)
        if scores:
            dt, dq, s_hat = net.forward_critic(*model_inputs(net, b), b["scene_dt"])
            got = (dt, dq, b["delta_t"], b["delta_q"], s_hat, b["scene_score"])
        else:
            dt, dq = net(*model_inputs(net, b))
            got = (dt, dq, b["delta_t"], b["delta_q"])
        for lst, v in zip(out, got, strict=True):
            lst.append(v.double().cpu().numpy())
    return tuple(np.concatenate(v) for v in out)


def critic_metrics(
    s_hat: np.ndarray, s: np.ndarray, views: np.ndarray, label_dt: np.ndarray, scale2: float
) -> dict[str, float]:
    """How a critic's choice among each sample's stored candidates ``views`` (N, K, 3) compares,
    in the scene's own scores ``s`` (N, K): ``critic_regret`` (the best score − the chosen one's,
    mean over samples), the same for a random candidate (the mean score) and for the candidate
    nearest the Eq. 2 label ``label_dt`` (N, 3), the view the regression head learns;
    ``critic_top1``: the share of samples where it chose the best; ``critic_loss``."""
    rows = np.arange(len(s))
    best = s.max(axis=1)
    dc = s_hat - s_hat.mean(1, keepdims=True) - (s - s.mean(1, keepdims=True))
    near = np.linalg.norm(views - label_dt[:, None], axis=-1).argmin(1)
    return {
        "critic_loss": float(np.mean(dc**2) / scale2),
        "critic_regret": float(np.mean(best - s[rows, s_hat.argmax(1)])),
        "random_regret": float(np.mean(best - s.mean(1))),
        "label_regret": float(np.mean(best - s[rows, near])),
        "critic_top1": float(np.mean(s_hat.argmax(1) == s.argmax(1))),
    }


def evaluate_split(
    net: MVPNet,
    loader,
    lambda_rot: float,
    device,
    critic: tuple[Path | str, float] | None = None,
) -> dict[str, float]:
    """Eq. 3's loss and the pose errors over the loader's split; ``critic`` (samples path,
    scale²) adds :func:`critic_metrics` on the split's stored candidates, from the same
    forward passes."""
    dt_hat, dq_hat, dt, dq, *scored = predict_split(net, loader, device, critic is not None)
    loss, _ = mvp_loss(*(torch.from_numpy(v) for v in (dt_hat, dq_hat, dt, dq)), lambda_rot)
    metrics = {"loss": float(loss), **pose_errors(dt_hat, dq_hat, dt, dq)}
    if critic is not None:
        s_hat, s = scored
        ds = loader.dataset
        views = read_arrays(critic[0], ds.split, ("scene_dt",))["scene_dt"][ds.rows]
        metrics |= critic_metrics(s_hat, s, views.astype(np.float64), dt, critic[1])
    return metrics


def holdout_objects(samples_path: Path | str, n: int, seed: int) -> tuple[int, ...]:
    """The ``n`` objects (``object_index`` values) that ``train.holdout_objects`` leaves out of
    training, drawn from the train split's objects with the training ``seed``; () for 0."""
    if n == 0:
        return ()
    ids = np.unique(read_arrays(samples_path, "train", ("object_index",))["object_index"])
    if n >= len(ids):
        raise MvpError(
            f"train.holdout_objects: {n}, but {samples_path}/train holds {len(ids)} objects; "
            f"hold out at most {len(ids) - 1} so that some remain to train on"
        )
    chosen = item_rng(seed, Stream.HOLDOUT).choice(ids, size=n, replace=False)
    return tuple(sorted(int(i) for i in chosen))


def train(
    samples_path: Path | str,
    cfg_model: ModelConfig,
    cfg_train: TrainConfig,
    seed: int,
    out_checkpoint: Path | str,
    metrics_path: Path | str,
    live_dir: Path | str,
) -> dict[str, Any]:
    """Train on ``samples.zarr`` ``train/``, evaluate on ``test/``; write checkpoint and metrics.

    Returns the metrics dict written to ``metrics_path``: per-split losses and errors of the
    final model, the reference predictors' errors, and ``beats_references``.  With
    ``train.holdout_objects``, the held-out objects' rows leave both splits, and their train
    split's rows are scored each epoch as ``holdout/`` (with the references' errors on them).
    """
    root, info = open_store(samples_path)
    if info.sizes["test"] == 0:
        raise MvpError(
            f"{samples_path}/test: empty; raise samples.test_fraction so training can be evaluated"
        )
    device = resolve_device(cfg_train.device)
    scene = cfg_model.critic  # the critic head trains on the samples' scene scores
    held = holdout_objects(samples_path, cfg_train.holdout_objects, seed)
    drop = held or None
    # decoded shards kept for the run (in this process): read once, not once per epoch
    blocks: dict = {}
    train_ds = SamplesDataset(
        samples_path,
        "train",
        shuffle=True,
        buffer=cfg_train.shuffle_buffer,
        seed=seed,
        cache=blocks,
        scene=scene,
        drop_objects=drop,
    )
    test_ds = SamplesDataset(
        samples_path, "test", shuffle=False, cache=blocks, scene=scene, drop_objects=drop
    )
    holdout_dl = None
    if held:
        holdout_ds = SamplesDataset(
            samples_path, "train", shuffle=False, cache=blocks, scene=scene, only_objects=held
        )
        holdout_dl = make_loader(holdout_ds, cfg_train.batch_size, cfg_train.num_workers)
    critic = None
    if scene:
        scores = read_arrays(samples_path, "train", ("scene_score",))["scene_score"]
        scale2 = float(np.mean(np.var(scores.astype(np.float64), axis=1)))
        if not scale2 > 0:
            raise MvpError(
                f"{samples_path}/train/scene_score: every sample's candidates score alike, so a "
                "critic has nothing to learn; check scoring.quality, or set model.critic: false"
            )
        critic = (cfg_train.critic_weight, scale2)
    scored = None if critic is None else (samples_path, critic[1])  # evaluate_split's critic
    train_dl = make_loader(train_ds, cfg_train.batch_size, cfg_train.num_workers)
    test_dl = make_loader(test_ds, cfg_train.batch_size, cfg_train.num_workers)
    live = Live(dir=str(live_dir), save_dvc_exp=False, dvcyaml=None)
    with torch.random.fork_rng(devices=[]), deterministic(device):
        torch.manual_seed(seed)
        net = build_model(cfg_model).to(device)
        opt = make_optimizer(net, cfg_train)
        sched = torch.optim.lr_scheduler.StepLR(opt, cfg_train.step_size, cfg_train.gamma)
        bar = tqdm(range(cfg_train.epochs), desc="train (epochs)", unit="epoch")
        for epoch in bar:
            train_ds.set_epoch(epoch)
            tr = train_epoch(net, train_dl, opt, cfg_train.lambda_rot, device, critic)
            te = evaluate_split(net, test_dl, cfg_train.lambda_rot, device, scored)
            for k, v in tr.items():
                live.log_metric(f"train/{k}", v)
            for k, v in te.items():
                live.log_metric(f"test/{k}", v)
            if holdout_dl is not None:
                ho = evaluate_split(net, holdout_dl, cfg_train.lambda_rot, device, scored)
                for k, v in ho.items():
                    live.log_metric(f"holdout/{k}", v)
            live.log_metric("lr", opt.param_groups[0]["lr"], plot=True)
            live.next_step()
            sched.step()
            bar.set_postfix(
                loss=f"{tr['loss']:.3f}",
                t_cm=f"{te['trans_err_cm']:.1f}",
                r_deg=f"{te['rot_err_deg']:.1f}",
                **({} if holdout_dl is None else {"holdout_cm": f"{ho['trans_err_cm']:.1f}"}),
            )
        train_eval = evaluate_split(
            net,
            make_loader(
                SamplesDataset(
                    samples_path, "train", shuffle=False, cache=blocks, drop_objects=drop
                ),
                cfg_train.batch_size,
            ),
            cfg_train.lambda_rot,
            device,
        )
    train_rows = None if not held else train_ds.rows

    def reference_errors(split: str, rows: np.ndarray | None) -> dict[str, dict[str, float]]:
        at = slice(None) if rows is None else rows
        truth = {
            k: v[at] for k, v in read_arrays(samples_path, split, ("delta_t", "delta_q")).items()
        }
        preds = reference_predictions(samples_path, train_rows, (split, rows))
        return {
            name: pose_errors(dt_hat, dq_hat, truth["delta_t"], truth["delta_q"])
            for name, (dt_hat, dq_hat) in preds.items()
        }

    refs = reference_errors("test", None if not held else test_ds.rows)
    beats_each = {
        name: all(te[k] < r[k] for k in ("trans_err_cm", "rot_err_deg")) for name, r in refs.items()
    }
    beats = all(beats_each.values())
    phash = params_hash(cfg_model, cfg_train)
    metrics = {
        "train": train_eval,
        "test": te,
        "reference": refs,
        "beats_references": bool(beats),
        "beats_reference": beats_each,
        "epochs": cfg_train.epochs,
        "n_train": len(train_ds),
        "n_test": len(test_ds),
        "params_hash": phash,
    }
    if held:
        names = list(root.attrs.get("object_ids", []))
        metrics |= {
            "holdout": ho,
            "reference_holdout": reference_errors("train", holdout_ds.rows),
            "holdout_objects": [names[i] if i < len(names) else str(i) for i in held],
            "n_holdout": len(holdout_ds),
        }
    if critic is not None:
        metrics["critic_scale2"] = critic[1]
    with atomic_file(out_checkpoint) as tmp:
        torch.save(
            checkpoint_payload(net.cpu(), cfg_model, info.n_points, info.mask_size, phash), tmp
        )
    write_json(metrics_path, metrics)
    live.end()
    return metrics
