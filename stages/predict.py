"""``mvp predict``: one observation (depth + mask) -> ΔT and the target camera pose, as JSON."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from stages._common import clean_errors

Pose7 = tuple[float, float, float, float, float, float, float]


@clean_errors
def predict(
    *,
    depth: Annotated[
        Path, typer.Option(exists=True, dir_okay=False, help="16-bit PNG in mm, or .npy in metres")
    ],
    mask: Annotated[
        Path, typer.Option(exists=True, dir_okay=False, help="target mask PNG (non-zero = target)")
    ],
    fx: Annotated[float, typer.Option(help="focal length x, pixels")],
    fy: Annotated[float, typer.Option(help="focal length y, pixels")],
    cx: Annotated[float, typer.Option(help="principal point x, pixels")],
    cy: Annotated[float, typer.Option(help="principal point y, pixels")],
    checkpoint: Annotated[Path, typer.Option(help="trained model")] = Path("models/mvpnet.pt"),
    cam_pose: Annotated[
        Pose7 | None,
        typer.Option(
            help="current camera pose x y z qw qx qy qz (world, OpenCV); needed by a model "
            "whose model.input_frame is gravity or world"
        ),
    ] = None,
    obj_pose: Annotated[
        Pose7 | None,
        typer.Option(
            help="the object's true pose x y z qw qx qy qz (world), with --cam-pose: needed "
            "only by the privileged ceiling (model.privileged_pose), which a robot cannot run"
        ),
    ] = None,
    params: Annotated[
        Path | None,
        typer.Option(
            dir_okay=False, help="params file: refuse a checkpoint of another model config"
        ),
    ] = None,
) -> None:
    """Predict the camera adjustment to the optimal observation viewpoint."""
    from pipeline.config import load_params
    from pipeline.geometry import object_in_camera
    from pipeline.inference import load_model, preprocess, read_depth, read_mask, target_pose
    from pipeline.inference import predict as run_model

    expected = load_params(params).model if params is not None else None
    # one decision per call: tracing (about 3 s) would cost far more than it saves (~3 ms)
    model = load_model(checkpoint, expected, trace=False)
    m, d = read_mask(mask), read_depth(depth)
    inputs = preprocess(
        m, depth=d, intrinsics=(fx, fy, cx, cy), n_points=model.n_points, mask_size=model.mask_size
    )
    # a checkpoint of a non-camera model.input_frame needs the pose (predict says so without it)
    if obj_pose is not None and cam_pose is None:
        raise typer.BadParameter("--obj-pose needs --cam-pose (the object's pose relative to it)")
    rel = None if obj_pose is None else object_in_camera(np.array(cam_pose), np.array(obj_pose))
    dt, dq = run_model(model, *inputs, None if cam_pose is None else np.array(cam_pose[3:]), rel)
    out = {"delta_t": dt.tolist(), "delta_q": dq.tolist()}
    if cam_pose is not None:
        out["target_pose"] = target_pose(np.array(cam_pose), dt, dq).tolist()
    typer.echo(json.dumps(out))


COMMAND = predict
