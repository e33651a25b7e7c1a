"""Franka Hand geometry: the one place detectors and physics read the gripper from.

Grasp frame convention (a 4x4 pose ``T`` in whatever frame the caller uses, camera or world):

* origin  = the grasp centre, midway between the two finger pads' centres;
* x axis  = the closing axis (finger A at origin - w/2 x, finger B at origin + w/2 x);
* z axis  = the approach axis: the direction the hand travels toward the object
            (the palm sits at origin - (FINGER_DEPTH) z, fingertips at origin + FINGER_DEPTH/2 z);
* y axis  = z × x (along the finger pads' width).

All lengths are metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_OPENING_M = 0.08  # Franka Hand stroke
FINGER_DEPTH_M = 0.05  # finger length along the approach axis
FINGER_WIDTH_M = 0.02  # pad extent along y
FINGER_THICKNESS_M = 0.012  # finger extent along x (outside the opening)
PALM_SIZE_M = (0.20, 0.06, 0.05)  # hand body: along x (closing), y, z (approach)
PREGRASP_OFFSET_M = 0.10  # pre-grasp standoff along -z (Procedure 1 / issue 6)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in the grasp frame: centre and half extents (metres)."""

    center: tuple[float, float, float]
    half: tuple[float, float, float]


def hand_boxes(width: float) -> list[Box]:
    """Collision boxes of the open hand at opening ``width``, in the grasp frame.

    Two fingers (outside the opening, so an object inside the opening never collides) and the
    palm behind them.  Detectors test observed points against these; physics builds the same
    shapes as MuJoCo geoms.
    """
    w = float(np.clip(width, 0.0, MAX_OPENING_M))
    fx = w / 2 + FINGER_THICKNESS_M / 2
    fz = 0.0
    finger_half = (FINGER_THICKNESS_M / 2, FINGER_WIDTH_M / 2, FINGER_DEPTH_M / 2)
    palm_half = (PALM_SIZE_M[0] / 2, PALM_SIZE_M[1] / 2, PALM_SIZE_M[2] / 2)
    palm_z = -FINGER_DEPTH_M / 2 - PALM_SIZE_M[2] / 2
    return [
        Box((-fx, 0.0, fz), finger_half),
        Box((fx, 0.0, fz), finger_half),
        Box((0.0, 0.0, palm_z), palm_half),
    ]


def hand_box_arrays(widths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`hand_boxes` of many openings at once: centres and half extents, (G, 3, 3) each
    (box order fingers A, B, palm).  The same arithmetic per element as ``hand_boxes``, so the
    values are bit-identical to it (``tests/test_tsdf_detector.py`` compares them)."""
    w = np.clip(np.asarray(widths, dtype=np.float64), 0.0, MAX_OPENING_M)
    fx = w / 2 + FINGER_THICKNESS_M / 2
    centres = np.zeros((len(w), 3, 3))
    centres[:, 0, 0] = -fx
    centres[:, 1, 0] = fx
    centres[:, 2, 2] = -FINGER_DEPTH_M / 2 - PALM_SIZE_M[2] / 2
    halves = np.empty((len(w), 3, 3))
    halves[:, :2] = (FINGER_THICKNESS_M / 2, FINGER_WIDTH_M / 2, FINGER_DEPTH_M / 2)
    halves[:, 2] = (PALM_SIZE_M[0] / 2, PALM_SIZE_M[1] / 2, PALM_SIZE_M[2] / 2)
    return centres, halves


def closing_region(width: float) -> Box:
    """The volume swept between the pads when closing from ``width`` (grasp frame)."""
    w = float(np.clip(width, 0.0, MAX_OPENING_M))
    return Box((0.0, 0.0, 0.0), (w / 2, FINGER_WIDTH_M / 2, FINGER_DEPTH_M / 2))


def swept(box: Box, back: float = PREGRASP_OFFSET_M) -> Box:
    """The volume ``box`` sweeps on the approach from the pre-grasp (``back`` metres along -z)."""
    cx, cy, cz = box.center
    hx, hy, hz = box.half
    return Box((cx, cy, cz - back / 2), (hx, hy, hz + back / 2))
