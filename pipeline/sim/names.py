"""Names of bodies, geoms and cameras in the MuJoCo scene (one place, no stray strings)."""

CAMERA = "view"
TABLE = "table"
WALL_PREFIX = "wall_"
OBJECT_PREFIX = "obj_"  # obj_0 is the target; obj_1.. are distractors
OBJECT_MESH_PREFIX = "hull_"


def object_body(i: int) -> str:
    return f"{OBJECT_PREFIX}{i}"
