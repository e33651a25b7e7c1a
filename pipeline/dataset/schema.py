"""Names and layouts of the Zarr stores that pass between stages (one place, no stray strings).

``data/views/`` (written by ``render``): a Zarr v3 group, one subgroup per object id.  Per object:

==================  ==============  ======================================================
array               shape / dtype   meaning
==================  ==============  ======================================================
``cam_pose``        (K, 7) f8       OpenCV camera frame in the world: xyz + quat w-x-y-z
``obj_points``      (K, N, 3) f4    object pixels back-projected, camera frame, metres;
                                    rows >= ``obj_count[k]`` are zero padding
``obj_count``       (K,) i4         valid rows of ``obj_points`` (0 = object not visible)
``scene_points``    (K, S, 3) f4    non-object points near the object (table, walls),
                                    voxelised, camera frame; padded like ``obj_points``
``scene_count``     (K,) i4
``mask``            (K, H, W) u1    object mask, only with ``render.save_masks``
``view_yaw``        (K,) f8         the object's yaw (rad, about world z) from its canonical
                                    resting pose in view k; only with several
                                    ``render.yaws_deg`` (views stored yaw after yaw).  The
                                    view's object pose is the ``obj_pose`` attribute so turned
==================  ==============  ======================================================

Group attributes: ``object_id``, ``name``, ``group`` (``similar``/``novel``), ``mesh`` (path
relative to the catalog root), ``scale``, ``obj_pose`` (7 floats, world), ``intrinsics``
(``fx fy cx cy width height``), ``table_z`` (world z of the table top), ``extent`` (3 floats,
object-frame bounding box after scaling).

``data/samples.zarr`` (written by ``samples``): groups ``train/`` and ``test/``, each with

==================  ==============  ======================================================
``mask``            (N, M, M) u1    binary target mask resized to ``samples.mask_size``
``points``          (N, P, 3) f4    masked cloud, camera frame, FPS to ``samples.n_points``
``delta_t``         (N, 3) f4       paper Eq. 2, camera frame, metres
``delta_q``         (N, 4) f4       paper Eq. 2, w-x-y-z, w >= 0
``cam_pose``        (N, 7) f8       initial camera pose (world, OpenCV)
``obj_pose``        (N, 7) f8       object pose (world)
``p_cam_obj``       (N, 3) f8       the object's optimum in its own frame (Eq. 1)
``object_index``    (N,) i4         index into the root attribute ``object_ids``
``sample_seed``     (N,) i8         the sample's key: (seed, "samples", index)
``rgb``             (N, M, M, 3) u1 randomised RGB frame, letterboxed like ``mask``; only
                                    with ``samples.rgb`` (never read by the model)
``scene_dt``        (N, K, 3) f4    ``samples.scene_views`` candidate views of the sample's
                                    own scene, as Eq. 2's Δt from the initial camera; only
                                    with ``samples.scene_scores`` (docs/critic.md)
``scene_score``     (N, K) f4       their ``scoring.quality`` in that scene
==================  ==============  ======================================================

Root attributes: ``n_points``, ``mask_size``, ``object_ids`` (list), ``intrinsics``, ``shard_size``.
"""

VIEW_ARRAYS = ("cam_pose", "obj_points", "obj_count", "scene_points", "scene_count")
VIEW_YAW = "view_yaw"  # optional (several render.yaws_deg)
SAMPLE_ARRAYS = (
    "mask",
    "points",
    "delta_t",
    "delta_q",
    "cam_pose",
    "obj_pose",
    "p_cam_obj",
    "object_index",
    "sample_seed",
)
RGB_ARRAY = "rgb"  # optional (samples.rgb)
SCENE_ARRAYS = ("scene_dt", "scene_score")  # optional (samples.scene_scores)
SPLITS = ("train", "test")
