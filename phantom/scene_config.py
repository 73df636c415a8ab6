"""The phantom's configuration: frozen, validated dataclasses read from the ``[phantom]`` table of a scene TOML.

Every number of the phantom lives in ``scenes/acrylic.toml`` or ``scenes/hand.toml``; the defaults here make
``PhantomConfig()`` a valid acrylic-type phantom, but the presets set their own values (read the TOML files).
Ranges are written ``(low, high)`` and sampled uniformly per phantom (or per vessel); ``low == high`` fixes the value.

Frame and units: millimetres, the left camera's OpenCV frame (x right, y down, z forward).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from phantom.common.config import ConfigError, check_extents, check_ranges, param, validate
from phantom.pose import PoseConfig
from phantom.relief import ReliefConfig

# PMMA at 850 nm: n = 1.4837 from the Kasarova 2007 dispersion formula, rounded (docs/rendering.md lists the
# sources of every material value). The one place the value is written in code: the slab's config default; the
# renderer, the labels and the optics report read it from the scene (``[phantom.slab] ior``).
PMMA_IOR = 1.484

Range = tuple[float, float]


@dataclass(frozen=True)
class VesselConfig:
    """Vessel trees: how many, how thick, how long, how deep, how curved, how branched (``[phantom.vessels]``)."""

    count: int = param(5, ge=1, le=100, help="number of vessel trees")
    diameter_mm: float = param(3.5, gt=0.0, le=20.0, help="nominal tube diameter")
    diameter_spread_mm: float = param(
        0.0, ge=0.0, le=10.0, help="each tree's diameter is uniform in diameter_mm +- this"
    )
    length_mm: tuple[float, float] = param((50.0, 90.0), gt=0.0, le=1000.0, help="end-to-end chord of the main path")
    direction_deg: tuple[float, float] = param(
        (0.0, 180.0), ge=-360.0, le=360.0, help="the phantom's main in-plane direction, from +x towards +y"
    )
    direction_spread_deg: float = param(
        20.0, ge=0.0, le=180.0, help="each tree's chord deviates from the main direction by up to this"
    )
    depth_mm: tuple[float, float] = param(
        (1.0, 3.0), ge=0.0, le=100.0, help="vessel top behind the front surface (slab far face or skin)"
    )
    tilt_max_deg: float = param(3.0, ge=0.0, lt=45.0, help="largest slope of the depth along a vessel")
    control_points: int = param(5, ge=2, le=32, help="spline control points along the chord")
    wiggle_mm: float = param(5.0, ge=0.0, le=100.0, help="largest sideways offset of a control point")
    min_radius_of_curvature_mm: float = param(
        15.0, gt=0.0, le=10000.0, help="tighter bends are rejected; at least the largest diameter"
    )
    spacing_mm: float = param(1.0, ge=0.0, le=100.0, help="least gap between the surfaces of two trees")
    step_mm: float = param(0.5, ge=0.05, le=5.0, help="centreline sample spacing (rings of the sweep)")
    segments_around: int = param(48, ge=8, le=256, help="vertices per ring of the sweep")
    branches_max: int = param(1, ge=0, le=4, help="branch slots per tree")
    branch_probability: float = param(0.3, ge=0.0, le=1.0, help="chance that a branch slot is used")
    branch_position: tuple[float, float] = param(
        (0.25, 0.75), ge=0.0, le=1.0, help="junction, as a fraction of the main path"
    )
    branch_length_mm: tuple[float, float] = param((20.0, 35.0), gt=0.0, le=1000.0, help="chord of a branch")
    branch_angle_deg: tuple[float, float] = param(
        (25.0, 50.0), gt=0.0, lt=90.0, help="angle between branch and main path"
    )
    branch_diameter_ratio: tuple[float, float] = param(
        (0.6, 0.85), gt=0.0, le=0.9, help="branch diameter / tree diameter (< 1: its start cap hides in the tree)"
    )
    max_attempts: int = param(50, ge=1, le=10000, help="placement tries per tree and per branch")
    layouts: int = param(10, ge=1, le=1000, help="fresh starts of the whole layout before giving up")

    def __post_init__(self) -> None:
        validate(self)
        check_ranges(self, "length_mm", "direction_deg", "depth_mm", "branch_position")
        check_ranges(self, "branch_length_mm", "branch_angle_deg", "branch_diameter_ratio")
        if self.diameter_spread_mm >= self.diameter_mm:
            raise ConfigError(
                f"key 'diameter_spread_mm' = {self.diameter_spread_mm!r} is out of range; "
                f"allowed: < diameter_mm ({self.diameter_mm!r})"
            )
        largest = self.diameter_mm + self.diameter_spread_mm
        if self.min_radius_of_curvature_mm < largest:
            raise ConfigError(
                f"key 'min_radius_of_curvature_mm' = {self.min_radius_of_curvature_mm!r} is out of range; "
                f"allowed: >= the largest diameter ({largest!r}) so that the sweep never folds"
            )
        if self.step_mm > self.min_radius_of_curvature_mm / 4.0:
            raise ConfigError(
                f"key 'step_mm' = {self.step_mm!r} is out of range; "
                f"allowed: <= min_radius_of_curvature_mm / 4 ({self.min_radius_of_curvature_mm / 4.0!r})"
            )

    @property
    def radius_range_mm(self) -> Range:
        """Smallest and largest tree radius."""
        return (
            (self.diameter_mm - self.diameter_spread_mm) / 2.0,
            (self.diameter_mm + self.diameter_spread_mm) / 2.0,
        )


@dataclass(frozen=True)
class SlabConfig:
    """The acrylic plate, a box parallel to the image plane (``[phantom.slab]``)."""

    thickness_mm: float = param(0.5, gt=0.0, le=50.0, help="plate thickness")
    z_near_mm: float = param(400.0, gt=0.0, le=10000.0, help="z of the face towards the cameras")
    x_mm: tuple[float, float] = param((-140.0, 190.0), ge=-10000.0, le=10000.0, help="x extent (covers both views)")
    y_mm: tuple[float, float] = param((-80.0, 80.0), ge=-10000.0, le=10000.0, help="y extent (covers both views)")
    ior: float = param(PMMA_IOR, ge=1.0, le=3.0, help="refractive index of the plate (PMMA, 850 nm)")

    def __post_init__(self) -> None:
        validate(self)
        check_extents(self, "x_mm", "y_mm")

    @property
    def z_far_mm(self) -> float:
        """z of the face away from the cameras."""
        return self.z_near_mm + self.thickness_mm


@dataclass(frozen=True)
class TextureConfig:
    """The background's procedural albedo: value noise in octaves plus fibres (``[phantom.background.texture]``)."""

    px_per_mm: float = param(6.0, ge=0.1, le=50.0, help="texture resolution")
    noise_cell_mm: float = param(12.0, ge=0.1, le=1000.0, help="lattice spacing of the coarsest noise octave")
    octaves: int = param(6, ge=1, le=12, help="noise octaves, each with half the lattice spacing")
    persistence: float = param(0.65, gt=0.0, le=1.0, help="amplitude ratio of one octave to the previous")
    fibres_per_cm2: float = param(8.0, ge=0.0, le=1000.0, help="fibre density")
    fibre_length_mm: tuple[float, float] = param((1.5, 6.0), gt=0.0, le=1000.0, help="fibre length")
    fibre_width_mm: float = param(0.15, gt=0.0, le=10.0, help="fibre width (Gaussian sigma)")
    fibre_bend: float = param(0.5, ge=0.0, le=3.0, help="largest turn of a fibre along its length, radians")
    fibre_strength: tuple[float, float] = param((0.5, 1.0), ge=0.0, le=1.0, help="a fibre's peak, before contrast")
    fibre_dark_fraction: float = param(0.6, ge=0.0, le=1.0, help="share of fibres darker than the paper")
    fibre_contrast: float = param(0.45, ge=0.0, le=1.0, help="how much a fibre darkens or lightens the paper")
    albedo_range: tuple[float, float] = param(
        (0.2, 0.8), ge=0.0, le=1.0, help="albedo of the darkest and brightest texel"
    )

    def __post_init__(self) -> None:
        validate(self)
        check_ranges(self, "fibre_length_mm", "fibre_strength", "albedo_range")


@dataclass(frozen=True)
class BackgroundConfig:
    """The textured surface behind the vessels, optionally tilted and curved (``[phantom.background]``).

    z(x, y) = z_mm + tan(tilt_x) dx + tan(tilt_y) dy + curvature (dx^2 + dy^2) / 2, with (dx, dy) measured from
    ``centre_mm``; a positive curvature bends the edges away from the cameras.
    """

    z_mm: float = param(410.0, gt=0.0, le=10000.0, help="z at centre_mm")
    centre_mm: tuple[float, float] = param(
        (25.0, 0.0), ge=-10000.0, le=10000.0, help="(x, y) pivot of tilt and curvature"
    )
    x_mm: tuple[float, float] = param(
        (-140.0, 190.0), ge=-10000.0, le=10000.0, help="x extent of the surface and its texture"
    )
    y_mm: tuple[float, float] = param(
        (-80.0, 80.0), ge=-10000.0, le=10000.0, help="y extent of the surface and its texture"
    )
    tilt_x_deg: tuple[float, float] = param((-2.0, 2.0), gt=-60.0, lt=60.0, help="slope along x, sampled per phantom")
    tilt_y_deg: tuple[float, float] = param((-2.0, 2.0), gt=-60.0, lt=60.0, help="slope along y, sampled per phantom")
    curvature_per_mm: tuple[float, float] = param(
        (0.0, 0.001), ge=0.0, le=1.0, help="1 / radius of the bulge, per phantom"
    )
    cell_mm: float = param(2.0, ge=0.1, le=1000.0, help="mesh grid spacing")
    texture: TextureConfig = dataclasses.field(default_factory=TextureConfig)
    relief: ReliefConfig | None = None  # a smooth random relief on top (phantom.relief); None: none

    def __post_init__(self) -> None:
        validate(self)
        check_extents(self, "x_mm", "y_mm")
        check_ranges(self, "tilt_x_deg", "tilt_y_deg", "curvature_per_mm")


@dataclass(frozen=True)
class TissueConfig:
    """The hand's skin-like tissue block with a gently curved skin surface (``[phantom.tissue]``).

    skin z(x, y) = skin_z_mm + (curvature_x dx^2 + curvature_y dy^2) / 2 around ``centre_mm``; the block's back
    face is the skin surface moved ``thickness_mm`` further from the cameras.
    """

    skin_z_mm: float = param(400.0, gt=0.0, le=10000.0, help="skin z at centre_mm")
    centre_mm: tuple[float, float] = param(
        (25.0, 0.0), ge=-10000.0, le=10000.0, help="(x, y) of the skin's nearest point"
    )
    x_mm: tuple[float, float] = param((-140.0, 190.0), ge=-10000.0, le=10000.0, help="x extent of the block")
    y_mm: tuple[float, float] = param((-80.0, 80.0), ge=-10000.0, le=10000.0, help="y extent of the block")
    thickness_mm: float = param(15.0, gt=0.0, le=1000.0, help="block depth along z")
    curvature_x_per_mm: tuple[float, float] = param(
        (0.0005, 0.001), ge=0.0, le=1.0, help="1 / radius along x, per phantom"
    )
    curvature_y_per_mm: tuple[float, float] = param(
        (0.002, 0.004), ge=0.0, le=1.0, help="1 / radius along y, per phantom"
    )
    cell_mm: float = param(2.5, ge=0.1, le=1000.0, help="mesh grid spacing")

    def __post_init__(self) -> None:
        validate(self)
        check_extents(self, "x_mm", "y_mm")
        check_ranges(self, "curvature_x_per_mm", "curvature_y_per_mm")


@dataclass(frozen=True)
class PhantomConfig:
    """A whole phantom (``[phantom]``): the scene kind, the vessels' region and clearance, and its parts.

    ``acrylic`` gets a slab and a background (defaults if their tables are absent) and no tissue; ``hand`` gets a
    tissue block (default if absent), no slab, and a background only if ``[phantom.background]`` is given.
    """

    scene: str = param("acrylic", choices=("acrylic", "hand"), help="scene kind")
    region_x_mm: tuple[float, float] = param(
        (-25.0, 75.0), ge=-10000.0, le=10000.0, help="x range the vessels stay inside"
    )
    region_y_mm: tuple[float, float] = param(
        (-35.0, 35.0), ge=-10000.0, le=10000.0, help="y range the vessels stay inside"
    )
    clearance_mm: float = param(
        0.5, ge=0.0, le=100.0, help="least gap from a vessel to the slab, the background and the tissue's back"
    )
    vessels: VesselConfig = dataclasses.field(default_factory=VesselConfig)
    slab: SlabConfig | None = None
    background: BackgroundConfig | None = None
    tissue: TissueConfig | None = None
    pose: PoseConfig | None = None  # a drawn pose of the whole phantom (phantom.pose); None: as built
    # Where the config was read from, for error messages; not a config key (from_table refuses it).
    source: str = dataclasses.field(default="<config>", init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        validate(self)
        check_ranges(self, "region_x_mm", "region_y_mm")
        if self.scene == "acrylic":
            if self.tissue is not None:
                raise ConfigError("key 'tissue' is not allowed in scene 'acrylic'; allowed in scene 'hand'")
            if self.slab is None:
                object.__setattr__(self, "slab", SlabConfig())
            if self.background is None:
                object.__setattr__(self, "background", BackgroundConfig())
        else:
            if self.slab is not None:
                raise ConfigError("key 'slab' is not allowed in scene 'hand' (no acrylic plate); allowed in 'acrylic'")
            if self.tissue is None:
                object.__setattr__(self, "tissue", TissueConfig())
        low = self.vessels.depth_mm[0]
        if low < self.clearance_mm:
            raise ConfigError(
                f"key 'vessels.depth_mm' = {self.vessels.depth_mm!r} is out of range; "
                f"allowed: first value >= clearance_mm ({self.clearance_mm!r})"
            )

    def with_source(self, source: str) -> PhantomConfig:
        """This config, remembering the file it came from (used in error messages)."""
        object.__setattr__(self, "source", str(source))
        return self
