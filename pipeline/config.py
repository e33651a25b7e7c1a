"""Typed models of each ``params.yaml`` section.

Every section is a frozen pydantic model with extra keys forbidden, so a typo in ``params.yaml``
fails loudly with the key's dotted name.  Stages load only the sections they read (see
``dvc.yaml``); library code receives these objects, never a raw dict.
"""

from __future__ import annotations

import typing
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from pipeline.errors import MvpError
from pipeline.model.registry import DEFAULT_POINT_ENCODERS, POINT_ENCODER_SETS


class ConfigError(MvpError, ValueError):
    """A params value is wrong; the message names the key and how to fix it."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Range = tuple[float, float]
# model.point_encoders: the sets registered in pipeline.model.registry (one place to add one)
PointEncoderSet = Literal[tuple(POINT_ENCODER_SETS)]  # type: ignore[valid-type]
# evaluate.detectors: pipeline.evaluation.DETECTORS (tests/test_config.py checks they agree)
Detector = Literal["antipodal", "tsdf", "contact_graspnet"]


def _check_range(name: str, r: Range, lo: float | None = None, hi: float | None = None) -> None:
    if not r[0] <= r[1]:
        raise ValueError(
            f"{name}: lower bound {r[0]} exceeds upper bound {r[1]}; write [low, high]"
        )
    if lo is not None and r[0] < lo:
        raise ValueError(f"{name}: {r[0]} is below the allowed minimum {lo}")
    if hi is not None and r[1] > hi:
        raise ValueError(f"{name}: {r[1]} is above the allowed maximum {hi}")


class ObjectsConfig(_Section):
    """The object catalog (paper: 65 similar + 18 novel objects)."""

    mesh_dir: str | None = Field(
        None, description="folder of .obj/.stl meshes; null = pybullet_data/random_urdfs"
    )
    mesh_scale: float = Field(1.0, gt=0, description="uniform scale to metres for mesh_dir meshes")
    default_extent_m: float = Field(
        0.075, gt=0, description="default catalog: largest bounding-box extent after scaling"
    )
    max_grasp_width_m: float = Field(
        0.07, gt=0, description="default catalog: keep meshes whose smallest extent is below this"
    )
    min_height_m: float = Field(
        0.035, ge=0, description="default catalog: keep meshes standing at least this tall"
    )
    n_similar: int = Field(65, ge=1)
    n_novel: int = Field(18, ge=0)
    density_kg_m3: float = Field(400.0, gt=0)
    mass_range_kg: Range = (0.05, 0.25)
    friction: float = Field(1.0, gt=0)

    @model_validator(mode="after")
    def _ranges(self) -> ObjectsConfig:
        _check_range("objects.mass_range_kg", self.mass_range_kg, lo=1e-3)
        return self


class SceneConfig(_Section):
    """Table and the semi-enclosed compartment (a cabinet cell open toward -y... see sim.scene)."""

    variant: Literal["cabinet", "open_table"] = "cabinet"
    table_height_m: float = Field(0.40, gt=0)
    compartment_width_m: float = Field(0.36, gt=0.05)
    compartment_depth_m: float = Field(0.30, gt=0.05)
    compartment_height_m: float = Field(0.30, gt=0.05)
    wall_thickness_m: float = Field(0.012, gt=0)
    object_setback_m: float = Field(
        0.12, gt=0, description="object centre behind the compartment's front opening"
    )


class CameraConfig(_Section):
    """A RealSense-D435-like pinhole (paper: 1280x720, vertical FOV ~42 deg)."""

    width: int = Field(320, ge=16, le=16384)
    height: int = Field(180, ge=16, le=16384)
    fovy_deg: float = Field(42.0, gt=1, lt=170)
    near_m: float = Field(0.03, gt=0)
    far_m: float = Field(3.0, gt=0)

    @model_validator(mode="after")
    def _planes(self) -> CameraConfig:
        if self.far_m <= self.near_m:
            raise ValueError("camera.far_m must exceed camera.near_m")
        return self


class ViewsConfig(_Section):
    """The admissible viewpoint region shared by render, samples and evaluate.

    Spherical coordinates about the object centre, azimuth 0 = straight out of the opening,
    elevation 0 = horizontal.  Side views only: elevation is capped below 75 deg (never top-down).
    """

    azimuth_deg: Range = (-60.0, 60.0)
    elevation_deg: Range = (0.0, 45.0)
    distance_m: Range = (0.35, 0.60)
    max_tries: int = Field(200, ge=1, description="redraws per viewpoint before giving up")

    @model_validator(mode="after")
    def _ranges(self) -> ViewsConfig:
        _check_range("views.azimuth_deg", self.azimuth_deg, lo=-180, hi=180)
        _check_range("views.elevation_deg", self.elevation_deg, lo=-30, hi=75)
        _check_range("views.distance_m", self.distance_m, lo=0.05)
        return self


class RenderConfig(_Section):
    n_views: int = Field(128, ge=1, description="candidate viewpoints per object (paper 1500)")
    n_points: int = Field(
        2048, ge=16, description="fixed size of each stored per-view object cloud"
    )
    scene_points: int = Field(2048, ge=16, description="fixed size of each stored scene cloud")
    scene_radius_m: float = Field(0.3, gt=0, description="keep scene points this near the object")
    scene_voxel_m: float = Field(0.01, gt=0)
    save_masks: bool = False
    yaws_deg: list[float] = Field(
        [0.0],
        min_length=1,
        description="object yaws (deg, about world z, from the canonical resting pose) to render "
        "n_views candidate views at each; [0] = the paper's canonical pose only.  Several give "
        "an optimum per yaw (optima.json yaw_bins) for samples.label: yaw",
    )

    @model_validator(mode="after")
    def _yaws(self) -> RenderConfig:
        y = self.yaws_deg
        if len(set(y)) != len(y) or any(not -180.0 <= v <= 180.0 for v in y):
            raise ValueError(f"render.yaws_deg {y}: give distinct yaws within [-180, 180] degrees")
        return self


class ScoringConfig(_Section):
    quality: str = Field("grasp", description="registered name or 'package.module:function'")
    repeats: int = Field(2, ge=1, description="detections per view (paper 5)")
    top_k: int = Field(10, ge=1, description="mean of the top-k grasp scores (paper 10)")
    friction_mu: float = Field(0.5, gt=0, description="friction coefficient of the cone test")
    n_candidates: int = Field(256, ge=8, description="contact points sampled per detection")
    approach_angles: int = Field(
        4, ge=1, description="approach directions tried about each closing axis (antipodal)"
    )
    surface_points: int = Field(2000, ge=2000, description="mesh samples for visible_surface")
    visible_tol_m: float = Field(0.004, gt=0)
    com_sigma_m: float = Field(
        0.03,
        ge=0,
        description="antipodal: grasps are weighted by exp(-(d / sigma)^2), d = grasp centre to "
        "the observed cloud's centroid (gravity torque about the closing axis); 0 = off",
    )
    refine: str | None = Field(
        None,
        description="a second quality (e.g. physics) run on each object's refine_top best views "
        "by `quality`; those views score it and the others 0 (docs/physics_labels.md)",
    )
    refine_top: int = Field(
        32, ge=1, description="views per object (per rendered yaw) that `refine` scores"
    )


class OptimumConfig(_Section):
    top_m: int = Field(
        4,
        ge=2,
        description="best views clustered; <= 4: each object's best single view (the default, "
        "docs/results.md, 'Best-view labels'; 16 before session 14; paper 800 of 1500)",
    )
    eps_scale: float = Field(1.5, gt=0)
    min_samples: int = Field(4, ge=1)
    ranked: int = Field(
        32,
        ge=1,
        description="each object's best-scoring views kept in optima.json (``ranked``), best "
        "first: samples.label eq1_admissible's and eq1_nearest's candidates "
        "(docs/admissible_labels.md)",
    )


class SamplesConfig(_Section):
    count: int = Field(6000, ge=1, description="total samples (paper 17k)")
    test_fraction: float = Field(0.1, ge=0, lt=1)
    shard_size: int = Field(256, ge=1, description="samples per Zarr shard")
    chunk_size: int | None = Field(
        None,
        ge=1,
        description="samples per Zarr chunk inside a shard; null = the whole shard, one decode "
        "per shard and array (1 = a chunk per sample: reading the default's training split took "
        "23.9 s instead of 0.57 s, benchmarks/store_read.py)",
    )
    n_points: int = Field(1024, ge=16)
    mask_size: int = Field(96, ge=16)
    dropout_max: float = Field(0.2, ge=0, lt=1, description="random point dropout fraction, max")
    yaw_deg: float = Field(30.0, ge=0, le=180)
    position_jitter_m: Range = (-0.03, 0.03)
    scale_range: Range = (0.9, 1.1)
    scale_levels: int = Field(3, ge=1, description="scales drawn from, evenly over scale_range")
    rot_offset_deg: float = Field(3.0, ge=0, le=20, description="random minor camera offsets")
    depth_noise: bool = False
    rgb: bool = Field(
        False, description="also store the randomised RGB frame (letterboxed to mask_size)"
    )
    light_intensity: Range = Field((0.3, 0.9), description="diffuse light intensity, per light")
    light_dir_deg: float = Field(20.0, ge=0, le=90, description="light direction jitter, max")
    colour_jitter: float = Field(0.25, ge=0, le=1, description="object/table/wall RGB offset, max")
    distractors: int = Field(0, ge=0, le=4)
    max_draws: int = Field(20, ge=1, description="redraws per sample before it is an error")
    label: Literal["eq1", "eq1_admissible", "eq1_nearest", "yaw", "world", "scene"] = Field(
        "eq1",
        description="the label's optimum: eq1 = the canonical-yaw optimum carried to the sample's "
        "pose by Eq. 1 (paper); eq1_admissible = the best of the optimum.ranked canonical views "
        "whose Eq. 1 position at the sample's pose is admissible; eq1_nearest = of those, the "
        "one whose Eq. 1 position lies nearest the optimum's (docs/admissible_labels.md); "
        "yaw = the optimum of the render.yaws_deg bin nearest the sample's yaw, carried by "
        "Eq. 1 for the rest; world = the canonical optimum's offset from the object kept fixed "
        "in the world, not turned with the object's yaw (docs/yaw_labels.md); scene = the best "
        "of samples.scene_views admissible views rendered in the sample's own scene and scored "
        "by scoring.quality, as the evaluation's oracle chooses (docs/scene_labels.md)",
    )
    wall_share: float = Field(
        0.0,
        ge=0,
        le=1,
        description="with samples.label eq1_admissible or eq1_nearest, or samples.keep_walls: the "
        "share of samples drawn at wall poses, where Eq. 1 carries the optimum out of the "
        "admissible region (about 18 % of free draws); 0 = as drawn, 1 = only wall poses (a wall "
        "policy's store, docs/wall_policy.md). Raise samples.max_draws with it: a wall pose takes "
        "about 5.5 draws (docs/admissible_labels.md)",
    )
    keep_walls: bool = Field(
        False,
        description="with samples.label eq1, yaw or world: keep a draw whose Eq. 1 label leaves "
        "the admissible region, with that label, instead of redrawing it, so the network learns "
        "Eq. 1's smooth function at the wall poses too and its raw prediction leaving the region "
        "tells a routed checkpoint to ask its wall network (mvp route, docs/wall_policy.md)",
    )
    scene_views: int = Field(
        16,
        ge=1,
        description="candidate views rendered and scored per sample for samples.label: scene "
        "and samples.scene_scores (results.oracle_views is 16)",
    )
    scene_scores: bool = Field(
        False,
        description="also store each sample's scene_views candidates and their scores in its "
        "own scene (scene_dt, scene_score), whatever the label: what a model.critic head is "
        "trained on (docs/critic.md); about 50x the samples stage's time",
    )

    @model_validator(mode="after")
    def _ranges(self) -> SamplesConfig:
        _check_range("samples.position_jitter_m", self.position_jitter_m)
        _check_range("samples.scale_range", self.scale_range, lo=0.1)
        _check_range("samples.light_intensity", self.light_intensity, lo=0.0)
        reranked = self.label in ("eq1_admissible", "eq1_nearest")
        if self.keep_walls and self.label not in ("eq1", "yaw", "world"):
            raise ValueError(
                f"samples.keep_walls: true needs samples.label eq1, yaw or world (samples.label: "
                f"{self.label} never labels a view outside the region); set samples.keep_walls: "
                "false"
            )
        if self.wall_share > 0 and not (reranked or self.keep_walls):
            raise ValueError(
                f"samples.wall_share: {self.wall_share} needs samples.label eq1_admissible or "
                f"eq1_nearest, or samples.keep_walls: true (samples.label: {self.label} has no "
                "label at a wall pose); set samples.wall_share: 0"
            )
        c = self.chunk_size
        if c is not None and (c > self.shard_size or self.shard_size % c):
            raise ValueError("samples.chunk_size must divide samples.shard_size (or be null)")
        return self


class ModelConfig(_Section):
    modalities: Literal["points_mask", "points", "mask"] = "points_mask"
    point_encoders: PointEncoderSet = DEFAULT_POINT_ENCODERS  # pipeline.model.registry
    fusion: Literal["transformer", "mlp"] = "transformer"
    input_frame: Literal["camera", "gravity", "world"] = Field(
        "world",
        description="frame of the cloud and of the prediction (pipeline/model/frames.py): "
        "camera (paper), gravity or world (built with the camera's known orientation)",
    )
    privileged_pose: bool = Field(
        False,
        description="the sim-only ceiling (docs/architecture.md, 'The privileged ceiling'): the "
        "object's true pose relative to the camera enters as a token; a robot does not know it",
    )
    critic: bool = Field(
        False,
        description="also a head that scores candidate views (docs/critic.md), trained on "
        "samples.scene_scores and used by the evaluation's critic relook; needs points",
    )
    width: int = Field(128, ge=8)
    layers: int = Field(2, ge=1)
    heads: int = Field(4, ge=1)
    centroids: int = Field(32, ge=4, description="last set-abstraction centroids = point tokens")
    mask_base_width: int = Field(16, ge=4, description="ResNet-18 stem width (standard: 64)")
    dropout: float = Field(0.0, ge=0, lt=1)
    backbone_checkpoint: str | None = None

    @model_validator(mode="after")
    def _heads(self) -> ModelConfig:
        if self.width % self.heads:
            raise ValueError("model.width must be divisible by model.heads")
        if self.critic and not self.use_points:
            raise ValueError(
                "model.critic scores views from the cloud's centroid: use model.modalities "
                "points_mask or points, or set model.critic: false"
            )
        return self

    @property
    def use_mask(self) -> bool:
        """The mask encoder runs (``modalities`` is ``points_mask`` or ``mask``)."""
        return "mask" in self.modalities

    @property
    def use_points(self) -> bool:
        """The point encoders and the centroid token run."""
        return "points" in self.modalities

    @property
    def needs_pose(self) -> bool:
        """The network needs the camera's orientation in the world (``input_frame`` not camera)."""
        return self.input_frame != "camera"

    @property
    def pose_token(self) -> bool:
        """The camera's orientation enters as a token: a mask-only model in a pose frame (with
        points, the cloud rotated into the frame carries it)."""
        return self.needs_pose and not self.use_points


class TrainConfig(_Section):
    epochs: int = Field(5, ge=1)
    batch_size: int = Field(32, ge=1)
    lr: float = Field(5e-4, gt=0)
    backbone_lr: float | None = Field(None, description="null = train.lr (from scratch)")
    weight_decay: float = Field(1e-4, ge=0)
    step_size: int = Field(
        1, ge=1, description="epochs per x gamma (paper: 20 of 100 epochs; 1 of the default 5)"
    )
    gamma: float = Field(0.7, gt=0, le=1)
    lambda_rot: float = Field(0.1, ge=0, description="Eq. 3 weight of the rotation term")
    critic_weight: float = Field(
        0.01,
        ge=0,
        description="weight of a model.critic head's loss, 1 = no better than a constant score "
        "(docs/critic.md); read only with model.critic",
    )
    holdout_objects: int = Field(
        0,
        ge=0,
        description="training objects whose samples the network never trains on, scored each "
        "epoch as holdout/ (an unseen-object error; docs/holdout.md); 0 = train on all",
    )
    num_workers: int = Field(0, ge=0)
    shuffle_buffer: int = Field(1024, ge=1)
    device: Literal["cpu", "cuda", "auto"] = "cpu"
    seed: int | None = Field(
        None,
        ge=0,
        description="the training's own seed (model init, data order); null = the global "
        "seed. Set it to train again on the same samples: the global seed moves every stage",
    )


# The evaluate stage's relooks by default: every registered one but optimized_aimed and
# label_world, two designs measured at power and not adopted (the README's `make results`
# headline, columns "aimed" and "label_world"), which `mvp results` still runs.  A method costs
# its render, detections and grasps in every trial (docs/architecture.md, "Evaluation speed").
STAGE_METHODS = (
    "initial",
    "optimized",
    "random",
    "heuristic",
    "oracle",
    "label",
    "world_mean",
    "label_yaw",
)


class EvaluateConfig(_Section):
    trials: int = Field(80, ge=1, description="trials per group (paper 250)")
    top_n: int = Field(5, ge=1, description="grasps executed per view (SR-5)")
    oracle_views: int = Field(32, ge=1)
    critic_views: int = Field(
        64,
        ge=1,
        description="candidate views a model.critic checkpoint scores in the critic relook "
        "(drawn as the oracle's, never rendered; docs/critic.md)",
    )
    grip_force_n: float = Field(20.0, gt=0)
    lift_m: float = Field(0.10, gt=0)
    bootstrap: int = Field(2000, ge=100)
    correlation_views: int = Field(200, ge=10)
    declutter_rounds: int = Field(10, ge=0)
    detectors: tuple[Detector, ...] = Field(
        ("antipodal", "tsdf"), description="grasp detectors run on every view, in this order"
    )
    novel_mesh_dir: str | None = Field(
        None,
        description="folder of .obj/.stl meshes evaluated as the novel group (scaled by "
        "objects.mesh_scale); null = the catalog's novel split",
    )
    methods: tuple[str, ...] | None = Field(
        STAGE_METHODS,
        description="the relooks the evaluate stage runs, 'initial' first (names registered in "
        "pipeline.evaluation.relook; null = every one); `mvp results` runs every one unless "
        "its --methods narrows them",
    )

    @model_validator(mode="after")
    def _detectors(self) -> EvaluateConfig:
        names = list(typing.get_args(Detector))
        if not self.detectors:
            raise ValueError(f"evaluate.detectors is empty; list at least one of {names}")
        if len(set(self.detectors)) != len(self.detectors):
            raise ValueError(f"evaluate.detectors={list(self.detectors)} lists a detector twice")
        return self

    @model_validator(mode="after")
    def _methods(self) -> EvaluateConfig:
        m = self.methods
        if m is None:
            return self
        if not m or m[0] != "initial":
            raise ValueError(
                f"evaluate.methods={list(m)}: list 'initial' first (the baseline every relook "
                "is paired with), then the relooks to run, or null for every one"
            )
        if len(set(m)) != len(m):
            raise ValueError(f"evaluate.methods={list(m)} lists a method twice")
        return self


class ResultsConfig(_Section):
    """``make results`` / ``mvp results``: the evaluation at power on the cached model.

    Never a DVC param (``results`` is not a stage): the evaluate settings apply, with these
    overrides; no decluttering, no quality scoring of the methods' views (no correlation)."""

    trials: int = Field(400, ge=1, description="paired trials per group (±4.5 SR-5 points)")
    oracle_views: int = Field(16, ge=1, description="the oracle's scored candidate views")
    bootstrap: int = Field(4000, ge=100)
    cgn_trials: int = Field(
        150,
        ge=0,
        description="paired trials per group for the contact_graspnet detector, on the first "
        "trials' scenes and views (0 = off; skipped when evaluate.detectors lists it already)",
    )
    cgn_methods: tuple[str, ...] = Field(
        ("initial", "optimized", "label", "heuristic", "random"),
        description="the relooks the contact_graspnet pass runs (initial first)",
    )


class ComputeConfig(_Section):
    """Never a DVC dep: it cannot change a byte of any output."""

    scheduler: str = Field("local", description="local | synchronous | tcp://host:port")
    workers: int = Field(2, ge=1)
    paused_limit_s: float = Field(
        300.0,
        gt=0,
        description="seconds every dask worker may stay paused at its memory limit, with no "
        "task finishing, before a map stops with an error (pipeline.parallel.PauseWatch)",
    )

    @model_validator(mode="after")
    def _scheduler(self) -> ComputeConfig:
        if self.scheduler not in ("local", "synchronous") and not self.scheduler.startswith(
            "tcp://"
        ):
            raise ValueError(
                f"compute.scheduler={self.scheduler!r}: use 'local', 'synchronous' or a "
                "'tcp://host:port' dask.distributed scheduler address"
            )
        return self


SECTIONS: dict[str, type[_Section]] = {
    "objects": ObjectsConfig,
    "scene": SceneConfig,
    "camera": CameraConfig,
    "views": ViewsConfig,
    "render": RenderConfig,
    "scoring": ScoringConfig,
    "optimum": OptimumConfig,
    "samples": SamplesConfig,
    "model": ModelConfig,
    "train": TrainConfig,
    "evaluate": EvaluateConfig,
    "results": ResultsConfig,
    "compute": ComputeConfig,
}


class Params(_Section):
    seed: int = 0
    objects: ObjectsConfig = ObjectsConfig()
    scene: SceneConfig = SceneConfig()
    camera: CameraConfig = CameraConfig()
    views: ViewsConfig = ViewsConfig()
    render: RenderConfig = RenderConfig()
    scoring: ScoringConfig = ScoringConfig()
    optimum: OptimumConfig = OptimumConfig()
    samples: SamplesConfig = SamplesConfig()
    model: ModelConfig = ModelConfig()
    train: TrainConfig = TrainConfig()
    evaluate: EvaluateConfig = EvaluateConfig()
    results: ResultsConfig = ResultsConfig()
    compute: ComputeConfig = ComputeConfig()


def _format_error(path: Path, err: ValidationError) -> str:
    first = err.errors()[0]
    key = ".".join(str(p) for p in first["loc"])
    msg = first["msg"].removeprefix("Value error, ")
    return f"{path}: {key}: {msg}"


def parse_params(raw: dict[str, Any], source: Path | str = "params.yaml") -> Params:
    try:
        return Params.model_validate(raw or {})
    except ValidationError as err:
        raise ConfigError(_format_error(Path(source), err)) from None


def load_params(path: Path | str = "params.yaml") -> Params:
    """Read and validate ``params.yaml``; raise :class:`ConfigError` naming the bad key."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such params file; run from the repo root or pass --params")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML ({err})") from None
    if raw is not None and not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping of sections at top level")
    return parse_params(raw or {}, path)


def resolve_path(p: str, root: Path | str = ".") -> Path:
    """A params path: absolute, or relative to the repo root."""
    q = Path(p).expanduser()
    return q if q.is_absolute() else Path(root) / q
