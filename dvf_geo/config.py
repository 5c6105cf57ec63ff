"""The typed run configuration: the paper's defaults, loadable from TOML, recorded in run.json.

A TOML file mirrors the sections below; every key is optional::

    max_displacement = 5.0
    [partition]
    k_graph = 12
    [refinement]
    thresholds = "reference"     # or "paper", or set delta1/delta2
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ConfigError

#: The MADD thresholds (delta1 in m, delta2 as a share of pairs) of the paper and of the
#: authors' reference implementation.
MADD_PRESETS = {"paper": (1.5, 0.1), "reference": (0.5, 0.15)}


@dataclass
class TilingConfig:
    """Recursive bisection of the epochs into tile pairs."""

    max_points_per_tile: int = 1_000_000
    #: Growth of each tile's target context beyond its core (m); None: the maximum
    #: displacement.
    margin: float | None = None
    #: Growth of the source context (m; at most ``margin``): it completes the patches
    #: that cross the core's edge; None: ``margin``. Smaller is faster, but cuts patches.
    source_margin: float | None = None


@dataclass
class SamplingConfig:
    """Resolution and adaptive voxel downsampling."""

    #: Voxel edge as a multiple of the tile's mean scan resolution.
    voxel_factor: float = 1.5


@dataclass
class PartitionConfig:
    """Superpoint partition in three levels (pgeof features + cut pursuit ``cp_d0_dist``)."""

    k_features: int = 20
    k_graph: int = 10
    #: Cut-pursuit regularisation of level 1 (on the points) and of levels 2 and 3 (on the
    #: previous level's patches, whose graph sums the edge weights between them).
    regularization: tuple[float, float, float] = (1.5, 20.0, 100.0)
    #: Weight of the (voxel-scaled) coordinates in the features, per level; with the
    #: regularisation it sets the patch size (about 45, 170 and 600 voxels).
    spatial_weight: tuple[float, float, float] = (0.1, 0.05, 0.03)
    #: Weight of the grey value (when colours exist).
    grey_weight: float = 1.0
    min_patch_points: int = 10
    #: Cut-pursuit iterations per level (level 1 needs the most to converge).
    iterations: tuple[int, int, int] = (15, 10, 10)


@dataclass
class DescriptorConfig:
    """3D point descriptors."""

    #: "fpfh" (Open3D) or a registered learned descriptor.
    name: str = "fpfh"
    normal_radius_factor: float = 2.5
    feature_radius_factor: float = 6.0
    max_nn: int = 50
    #: Descriptors are computed on keypoints: a voxel grid of this many voxels.
    keypoint_factor: float = 2.5
    #: Checkpoint file of a learned descriptor.
    checkpoint: str | None = None


@dataclass
class CoarseConfig:
    """Coarse patch matching from 3D."""

    #: Pooling of point descriptors into patch descriptors: "mean" or "max".
    pooling: str = "mean"
    #: Nearest feature neighbours kept per source keypoint (within max displacement).
    k_point_matches: int = 2
    #: Descriptor search within the maximum displacement: "auto" (exact where it looks at
    #: few targets, else an inverted file whose cost does not grow with the radius),
    #: "exact" or "inverted" (see dvf_geo.engine.search).
    search: str = "auto"
    #: Also propose, per source patch, the target patch most voted by point matches.
    votes: bool = True
    #: Per source patch, the centroid translations to its k most similar target patches
    #: are tried as motion hypotheses too.
    top_k: int = 3


@dataclass
class RefinementConfig:
    """MADD isometry test of patch matches."""

    enabled: bool = True
    #: "paper" (1.5, 0.1) or "reference" (0.5, 0.15); delta1/delta2 override it.
    thresholds: str = "reference"
    delta1: float | None = None
    delta2: float | None = None

    def deltas(self) -> tuple[float, float]:
        """The (delta1, delta2) in force."""
        d1, d2 = MADD_PRESETS[self.thresholds]
        return (d1 if self.delta1 is None else self.delta1,
                d2 if self.delta2 is None else self.delta2)


@dataclass
class FineConfig:
    """Robust Kabsch (RANSAC) + point-to-point ICP per patch match."""

    min_matches: int = 10
    ransac_iterations: int = 256
    #: RANSAC inlier distance as a multiple of the voxel size.
    ransac_threshold_factor: float = 3.0
    icp_iterations: int = 6
    #: "point_to_plane" (target normals; converges in a few iterations on natural surfaces,
    #: see BENCHMARKS.md) or "point_to_point" (the paper's).
    icp: str = "point_to_plane"
    #: ICP correspondence distance as a multiple of the voxel size.
    icp_distance_factor: float = 2.5
    #: Also try "identity" (no motion) and "neighbours" (motions of adjacent patches).
    hypotheses: tuple[str, ...] = ("matches", "identity", "neighbours")
    #: A patch is valid if this share of its points lies within ``inlier_factor`` voxels
    #: of the target after ICP, and their RMS distance is at most ``max_rmse_factor``
    #: voxels.
    min_inlier_fraction: float = 0.7
    inlier_factor: float = 1.5
    max_rmse_factor: float = 0.8
    #: ... and their RMS residual at most this many times the level's median residual.
    max_rmse_ratio: float = 2.0
    #: Reject fits that an in-plane shift of ``ambiguity_shift`` voxels hardly worsens
    #: (flat or ridge-like patches, whose motion geometry cannot tell).
    ambiguity_shift: float = 1.5
    min_distinctiveness: float = 1.2
    #: Rounds of propagating motions to adjacent patches.
    propagation_rounds: int = 2
    #: After level integration, let voxels near motion boundaries take the best-fitting
    #: motion among their neighbours' (see :func:`dvf_geo.engine.integrate.select_locally`).
    local_selection: bool = True
    #: Then cut new patches from the unexplained voxels (source voxels without an estimate,
    #: target voxels no estimate explains), the connected components of voxels at most
    #: two voxels apart, and fit them too (moving boulders; see
    #: :mod:`dvf_geo.engine.residual`; 3d and fusion modes). A component's motion goes only to
    #: the voxels it fits; these estimates count as level 1 (the finest patches).
    unexplained_patches: bool = True
    #: Estimated voxels whose window residual under their motion is over ``refit_ratio``
    #: times the fit limit (``max_rmse_ratio`` times the median) count as unexplained
    #: too, and a motion of the pass replaces theirs where it fits (0: never).
    refit_ratio: float = 8.0
    #: Estimated voxels whose motion turns by more than ``refit_rotation_deg`` count as
    #: unexplained too (0: never): a patch of a rounded boulder fits a wrong turn about
    #: as well as the true one, the whole boulder registered as an object does not.
    refit_rotation_deg: float = 6.0
    #: ... and register each such component as a rigid object onto nearby target
    #: components from a grid of start rotations (steps of ``object_rotation_step_deg``
    #: up to ``object_max_rotation_deg``; 0 switches it off), matching by position (a
    #: turned boulder is lit differently; see :mod:`dvf_geo.engine.objects`).
    #: Source components spread wider than ``object_max_radius`` (RMS distance of their
    #: points to their centre, m) are not objects and are left out.
    object_max_rotation_deg: float = 35.0
    object_rotation_step_deg: float = 15.0
    object_max_radius: float = 4.0
    #: An object voxel's window residual (see ``max_rmse_ratio``) leaves out its
    #: ``object_window_trim`` worst points: where an object turned, some of its points
    #: turned out of sight.
    object_window_trim: int = 2
    #: An object voxel that does not fit its motion still takes it if it lies within
    #: ``object_extent_factor`` times the extent of the object voxels that fit (a rigid
    #: object moves as a whole, the faces it turned away cannot show it; 0: never).
    object_extent_factor: float = 1.0
    #: Object motions score against the target components and the target points within
    #: ``object_score_ring`` resolutions of them (the ground at a moved boulder's foot;
    #: 0: the components only).
    object_score_ring: float = 2.0
    #: The best starts' ICP matches within 1.5 resolutions for 2 iterations, then within
    #: ``object_icp_distance`` resolutions (wider, faces turned out of sight find false
    #: partners and pull the true motion away).
    object_icp_distance: float = 0.75
    #: Voxels of the unexplained components still without an estimate try the motions
    #: of the estimated voxels within ``fill_radius`` metres and take the best that fits
    #: (see :func:`dvf_geo.engine.integrate.fill_motions`; 0: never).
    fill_radius: float = 2.0


@dataclass
class ImagesConfig:
    """2D matching of the epochs' camera images, lifting to 3D and fusion (modes 2d, fusion)."""

    #: Image matcher (see :data:`dvf_geo.matchers.MATCHERS`).
    matcher: str = "xfeat"
    #: Weight file of a learned matcher that does not ship its weights.
    weights: str | None = None
    max_keypoints: int = 8192
    #: Images per epoch and tile, the best by z-buffered visible tile points (the paper:
    #: 1); 0: as many as add at least 5 % of the tile's points each.
    per_tile: int = 0
    #: Crop windows (width, height) in pixels (overlapping by half; see
    #: :func:`dvf_geo.engine.views.crop_pairs`).
    crop_size: tuple[int, int] = (1280, 960)
    #: Lifting: a pixel match takes the nearest visible projected point within this
    #: distance (pixels), then the surface point of its ray.
    pixel_threshold: float = 5.0
    #: Measure each image pair's systematic pixel offset (camera poses off by a few
    #: pixels) against the geometry and remove it before lifting, its uncertainty kept in
    #: the anchored motions' covariance; a pair whose offset cannot be measured (too little
    #: distinct relief) is then not used.
    correct_poses: bool = True
    #: Keep lifted matches whose motion is within this many voxels of the median motion
    #: of their 8 nearest matches (wrong image matches go where no neighbour goes); 0: all.
    consistency: float = 1.0
    #: A source patch's 2D patch match is the target patch with the most lifted matches,
    #: if it has at least this many.
    min_votes: int = 3
    #: Conflicting 3D and 2D patch matches of a source patch: "score" tries both and keeps
    #: the better fit (with the 2D matches' agreement); "prefer-2d" drops the 3D ones.
    fusion_rule: str = "score"
    #: Weight of each lifted match (as a point-to-point term) against the point-to-plane
    #: terms in ICP, and the fewest agreeing lifted matches that make a patch "anchored"
    #: (its in-plane motion then comes from the images and the geometric ambiguity test
    #: is waived).
    anchor_weight: float = 0.1
    min_anchors: int = 4
    #: Image matches steer the hypotheses of patches whose normal spread (smallest over
    #: largest eigenvalue of the normals' scatter) is below this: flat or ridge-like ones.
    flat_spread: float = 0.01
    #: Bonus, in hypothesis scoring, for agreeing with all of a patch's lifted matches.
    agreement_weight: float = 0.5
    #: Torch threads of the matcher (None: torch's default).
    threads: int | None = None


@dataclass
class M3C2Config:
    """The M3C2 baseline (PDAL ``filters.m3c2`` option names and defaults)."""

    normal_radius: float = 2.0
    cyl_radius: float = 2.0
    #: Half-length of the cylinder (m); None: the maximum displacement.
    cyl_halflen: float | None = None
    reg_error: float = 0.0


@dataclass
class PiecewiseICPConfig:
    """The Piecewise ICP baseline: uniform tiles, one ICP each."""

    tile_size: float = 5.0
    iterations: int = 30
    max_distance: float = 1.0
    inlier_distance: float = 0.3
    min_points: int = 10
    min_fitness: float = 0.5


@dataclass
class RunConfig:
    """Everything ``dvfgeo run`` needs; defaults follow the paper."""

    max_displacement: float = 10.0
    #: Co-registration error of the two epochs (m, 1σ per axis), added in quadrature to
    #: every covariance and normal distance variance; also the m3c2 baseline's reg_error.
    registration_error: float = 0.0
    #: An independent self-check: "backward" also estimates target to source and marks the
    #: vectors whose round trip closes within their 95 % region (DVFConsistent); None: none.
    check: str | None = None
    #: "3d", "2d" or "fusion" (images); None: fusion when images are given, else 3d.
    mode: str | None = None
    levels: tuple[int, ...] = (1, 2, 3)
    seed: int = 0
    tiling: TilingConfig = field(default_factory=TilingConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    partition: PartitionConfig = field(default_factory=PartitionConfig)
    descriptor: DescriptorConfig = field(default_factory=DescriptorConfig)
    coarse: CoarseConfig = field(default_factory=CoarseConfig)
    refinement: RefinementConfig = field(default_factory=RefinementConfig)
    fine: FineConfig = field(default_factory=FineConfig)
    images: ImagesConfig = field(default_factory=ImagesConfig)
    m3c2: M3C2Config = field(default_factory=M3C2Config)
    piecewise_icp: PiecewiseICPConfig = field(default_factory=PiecewiseICPConfig)

    def __post_init__(self) -> None:
        validate(self)

    def to_dict(self) -> dict:
        """Plain JSON-ready dictionary."""
        return dataclasses.asdict(self)

    @property
    def margin(self) -> float:
        """Tile target context margin in metres."""
        m = self.tiling.margin
        return self.max_displacement if m is None else m

    @property
    def source_margin(self) -> float:
        """Tile source context margin in metres."""
        m = self.tiling.source_margin
        return self.margin if m is None else min(m, self.margin)


def validate(cfg: RunConfig) -> None:
    """Raise :class:`ConfigError` for values outside their domain."""
    checks = [
        (cfg.max_displacement > 0, "max_displacement must be > 0"),
        (isinstance(cfg.registration_error, (int, float))
         and math.isfinite(cfg.registration_error) and cfg.registration_error >= 0,
         "registration_error must be a finite number >= 0"),
        (cfg.mode in (None, "3d", "2d", "fusion"), "mode must be 3d, 2d or fusion"),
        (cfg.check in (None, "backward"), "check must be backward (or unset)"),
        (len(cfg.levels) > 0 and set(cfg.levels) <= {1, 2, 3}, "levels must be among 1, 2, 3"),
        (cfg.tiling.max_points_per_tile >= 1000, "tiling.max_points_per_tile must be >= 1000"),
        (cfg.tiling.margin is None or cfg.tiling.margin >= 0, "tiling.margin must be >= 0"),
        (cfg.tiling.source_margin is None or cfg.tiling.source_margin >= 0,
         "tiling.source_margin must be >= 0"),
        (cfg.sampling.voxel_factor > 0, "sampling.voxel_factor must be > 0"),
        (len(cfg.partition.regularization) == 3 and min(cfg.partition.regularization) > 0,
         "partition.regularization needs three values > 0"),
        (len(cfg.partition.spatial_weight) == 3, "partition.spatial_weight needs three values"),
        (cfg.partition.min_patch_points >= 3, "partition.min_patch_points must be >= 3"),
        (cfg.descriptor.name in ("fpfh",) or cfg.descriptor.checkpoint is not None,
         f"unknown descriptor {cfg.descriptor.name!r} (fpfh, or a learned one with a "
         "checkpoint)"),
        (cfg.coarse.pooling in ("mean", "max"), "coarse.pooling must be mean or max"),
        (cfg.coarse.search in ("auto", "exact", "inverted"),
         "coarse.search must be auto, exact or inverted"),
        (cfg.refinement.thresholds in MADD_PRESETS,
         f"refinement.thresholds must be one of {', '.join(MADD_PRESETS)}"),
        (cfg.fine.min_matches >= 3, "fine.min_matches must be >= 3"),
        (set(cfg.fine.hypotheses) <= {"matches", "identity", "neighbours"}
         and len(cfg.fine.hypotheses) > 0,
         "fine.hypotheses must be among matches, identity, neighbours"),
        (0 < cfg.fine.min_inlier_fraction <= 1, "fine.min_inlier_fraction must be in (0, 1]"),
        (cfg.fine.icp in ("point_to_point", "point_to_plane"),
         "fine.icp must be point_to_point or point_to_plane"),
        (cfg.fine.object_max_rotation_deg >= 0, "fine.object_max_rotation_deg must be >= 0"),
        (cfg.fine.object_rotation_step_deg > 0, "fine.object_rotation_step_deg must be > 0"),
        (cfg.fine.object_max_radius > 0, "fine.object_max_radius must be > 0"),
        (0 <= cfg.fine.object_window_trim <= 8, "fine.object_window_trim must be in 0..8"),
        (cfg.fine.refit_ratio >= 0, "fine.refit_ratio must be >= 0"),
        (0 <= cfg.fine.refit_rotation_deg <= 180, "fine.refit_rotation_deg must be in 0..180"),
        (cfg.fine.fill_radius >= 0, "fine.fill_radius must be >= 0"),
        (cfg.fine.object_extent_factor >= 0, "fine.object_extent_factor must be >= 0"),
        (cfg.fine.object_score_ring >= 0, "fine.object_score_ring must be >= 0"),
        (cfg.fine.object_icp_distance > 0, "fine.object_icp_distance must be > 0"),
        (cfg.images.per_tile >= 0, "images.per_tile must be >= 0"),
        (min(cfg.images.crop_size) >= 64, "images.crop_size must be at least 64 pixels"),
        (cfg.images.pixel_threshold > 0, "images.pixel_threshold must be > 0"),
        (cfg.images.min_votes >= 1, "images.min_votes must be >= 1"),
        (cfg.images.fusion_rule in ("score", "prefer-2d"),
         "images.fusion_rule must be score or prefer-2d"),
    ]
    for ok, message in checks:
        if not ok:
            raise ConfigError(message)


def _coerce(value, hint, where: str):
    """Check/convert a TOML value against a type hint."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as exc:
                errors.append(exc)
        raise errors[0]
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list")
        inner = args[0] if args else object
        if len(args) > 1 and args[1] is not Ellipsis and len(value) != len(args):
            raise ConfigError(f"{where} must have {len(args)} values")
        return tuple(_coerce(v, inner, where) for v in value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, not {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, not {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, not {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, not {value!r}")
        return value
    return value


#: Options of earlier versions that became constants of the engine or went with the
#: mechanism they tuned (issue 20: fewer, meaningful options).
RETIRED = frozenset({
    "fine.score_points", "fine.local_selection_rounds", "images.crop_overlap",
    "images.min_crop_share", "fine.object_grey_weight", "fine.object_grey_score",
    "sampling.resolution_sample", "partition.split_iterations", "refinement.max_pairs",
    "partition.nested", "partition.relief_weight", "partition.relief_k",
    "fine.ambiguity_floor", "fine.residual_edge_factor", "images.min_new_share"})


def from_dict(data: dict, cls=RunConfig, where: str = ""):
    """Build a configuration from a (TOML) dictionary, rejecting unknown keys (and saying
    so where a key is an option of an earlier version: :data:`RETIRED`)."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        key = f"{where}{unknown[0]}"
        if key in RETIRED:
            raise ConfigError(f"{key!r} is no longer an option (retired in an earlier "
                              "version: a constant of the engine, or gone with what it "
                              "tuned): remove it")
        raise ConfigError(f"unknown setting {key!r}")
    kwargs = {}
    for key, value in data.items():
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}{key} must be a table")
            kwargs[key] = from_dict(value, hint, f"{where}{key}.")
        else:
            kwargs[key] = _coerce(value, hint, f"{where}{key}")
    return cls(**kwargs)


def load_config(path: str | Path | None = None, **overrides) -> RunConfig:
    """Load a TOML configuration file (or the defaults) and apply top-level overrides.

    Raises
    ------
    ConfigError
        The file is missing, not TOML, or holds unknown keys or wrong types; the message
        names the file.
    """
    data: dict = {}
    if path is not None:
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError("configuration file not found", path) from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"not a valid TOML file ({exc})", path) from None
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return from_dict(data)
    except ConfigError as exc:
        if path is None:
            raise
        raise ConfigError(exc.message, path) from None
