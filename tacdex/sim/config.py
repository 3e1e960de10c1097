"""Sensor configurations: validated, frozen dataclasses.

:class:`SensorConfig` holds everything that defines one GelSight-family sensor: camera
resolution and scale, marker grid, gel mechanics and lights. :func:`gelslim3` (the default)
and :func:`gelsight_mini` give the published parameters (see DESIGN.md §3).
:class:`ImageOptions` holds the seeded image randomisation (noise, vignetting, lighting).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from tacdex.errors import ConfigError


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ConfigError(name, value, "a finite number > 0")


def check_range(name: str, value: float, lo: float, hi: float) -> None:
    """Raise :class:`ConfigError` unless ``value`` is a finite number in [lo, hi]."""
    if not (isinstance(value, int | float) and math.isfinite(value) and lo <= value <= hi):
        raise ConfigError(name, value, f"a finite number in [{lo}, {hi}]")


@dataclass(frozen=True)
class Light:
    """One LED of the sensor.

    Attributes:
        direction: unit-free 3-vector in the sensor frame S pointing from the gel towards the
            light (z > 0 is outside the gel, where the camera looks from behind).
        color: RGB intensity in [0, 255] units contributed by a surface facing the light.
    """

    direction: tuple[float, float, float]
    color: tuple[float, float, float]

    def __post_init__(self) -> None:
        if len(self.direction) != 3 or not all(math.isfinite(c) for c in self.direction):
            raise ConfigError("Light.direction", self.direction, "three finite numbers")
        if math.hypot(*self.direction) == 0:
            raise ConfigError("Light.direction", self.direction, "a non-zero vector")
        if len(self.color) != 3 or not all(0 <= c <= 255 for c in self.color):
            raise ConfigError("Light.color", self.color, "three numbers in [0, 255]")


@dataclass(frozen=True)
class SensorConfig:
    """One GelSight-family sensor.

    Attributes:
        name: identifier (``gelslim3``, ``gelsight_mini``, ...).
        height_px, width_px: camera image size H x W in pixels.
        mm_per_px: image scale at the gel surface (mm per pixel).
        fps: camera frame rate (Hz).
        marker_pitch_mm: marker grid pitch (mm); used when ``marker_grid`` is None.
        marker_grid: explicit (rows, cols) marker count, spread evenly over the image.
        marker_radius_mm: marker dot radius (mm).
        gel_thickness_mm: elastomer thickness (mm); a press must stay below it.
        gel_size_mm: (x, y) size of the gel pad (mm), may exceed the camera footprint.
        normal_stiffness_n_per_m3: Winkler foundation modulus k_n: pressure (Pa) per metre
            of local indentation.
        shear_stiffness_n_per_m3: brush stiffness k_t: shear traction (Pa) per metre of
            local tangential surface displacement.
        kernel_sigma_mm: width (mm) of the gel's elastic spreading kernel (Gaussian sigma),
            used for the indentation skirt and the marker displacement field.
        background_rgb: base colour of the flat lit gel (0-255).
        lights: the coloured LEDs used for shading.
        shading_gain: scales the Lambertian shading of surface slopes.
        marker_darkness: marker dot transmission loss in [0, 1] (1 = black).
    """

    name: str = "gelslim3"
    height_px: int = 320
    width_px: int = 427
    mm_per_px: float = 0.106
    fps: float = 90.0
    marker_pitch_mm: float = 1.6
    marker_grid: tuple[int, int] | None = None
    marker_radius_mm: float = 0.32
    gel_thickness_mm: float = 3.0
    gel_size_mm: tuple[float, float] = (60.0, 40.0)
    normal_stiffness_n_per_m3: float = 8.0e7
    shear_stiffness_n_per_m3: float = 2.5e7
    kernel_sigma_mm: float = 0.8
    background_rgb: tuple[float, float, float] = (112.0, 118.0, 110.0)
    lights: tuple[Light, ...] = field(
        default_factory=lambda: (
            Light((1.0, 0.0, 0.6), (150.0, 0.0, 40.0)),
            Light((-1.0, 0.0, 0.6), (30.0, 0.0, 150.0)),
            Light((0.0, -1.0, 0.6), (0.0, 160.0, 0.0)),
        )
    )
    shading_gain: float = 1.0
    marker_darkness: float = 0.85

    def __post_init__(self) -> None:
        for name in ("height_px", "width_px"):
            value = getattr(self, name)
            if not (isinstance(value, int) and 16 <= value <= 4096):
                raise ConfigError(name, value, "an integer in [16, 4096]")
        for name in (
            "mm_per_px",
            "fps",
            "marker_pitch_mm",
            "marker_radius_mm",
            "gel_thickness_mm",
            "normal_stiffness_n_per_m3",
            "shear_stiffness_n_per_m3",
            "kernel_sigma_mm",
        ):
            _check_positive(name, getattr(self, name))
        if self.marker_grid is not None and not (
            len(self.marker_grid) == 2
            and all(isinstance(n, int) and n >= 1 for n in self.marker_grid)
        ):
            raise ConfigError("marker_grid", self.marker_grid, "None or (rows >= 1, cols >= 1)")
        if self.marker_radius_mm * 2 >= self.marker_pitch_mm and self.marker_grid is None:
            raise ConfigError(
                "marker_radius_mm",
                self.marker_radius_mm,
                f"< half the pitch {self.marker_pitch_mm}",
            )
        if len(self.gel_size_mm) != 2:
            raise ConfigError("gel_size_mm", self.gel_size_mm, "(x_mm, y_mm)")
        for v in self.gel_size_mm:
            _check_positive("gel_size_mm", v)
        if len(self.background_rgb) != 3 or not all(0 <= c <= 255 for c in self.background_rgb):
            raise ConfigError("background_rgb", self.background_rgb, "three numbers in [0, 255]")
        if not self.lights:
            raise ConfigError("lights", self.lights, "at least one Light")
        check_range("shading_gain", self.shading_gain, 0.0, 10.0)
        check_range("marker_darkness", self.marker_darkness, 0.0, 1.0)

    @property
    def m_per_px(self) -> float:
        """Image scale in metres per pixel."""
        return self.mm_per_px * 1e-3

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape (H, W) in pixels."""
        return (self.height_px, self.width_px)

    @property
    def footprint_m(self) -> tuple[float, float]:
        """Camera footprint (x extent, y extent) on the gel in metres."""
        return (self.width_px * self.m_per_px, self.height_px * self.m_per_px)

    def with_(self, **changes: object) -> SensorConfig:
        """Return a validated copy with some fields changed."""
        return replace(self, **changes)


def gelslim3() -> SensorConfig:
    """GelSlim 3.0: 427 x 320 px at 90 fps, 0.106 mm/px, dense 1.6 mm marker grid."""
    return SensorConfig()


def gelsight_mini() -> SensorConfig:
    """GelSight Mini: 320 x 240 px at 25 fps, 0.0634 mm/px, 7 x 9 markers."""
    return SensorConfig(
        name="gelsight_mini",
        height_px=240,
        width_px=320,
        mm_per_px=0.0634,
        fps=25.0,
        marker_pitch_mm=2.2,
        marker_grid=(7, 9),
        marker_radius_mm=0.35,
        gel_size_mm=(20.3, 15.2),
        kernel_sigma_mm=0.6,
        background_rgb=(120.0, 112.0, 118.0),
    )


SENSORS = {"gelslim3": gelslim3, "gelsight_mini": gelsight_mini}


def sensor_config(name: str) -> SensorConfig:
    """Look up a named sensor configuration (``gelslim3`` or ``gelsight_mini``)."""
    try:
        return SENSORS[name]()
    except KeyError:
        raise ConfigError("sensor", name, f"one of {sorted(SENSORS)}") from None


@dataclass(frozen=True)
class ImageOptions:
    """Seeded image randomisation applied on top of the physical render.

    All intensities are in 0-255 units. With the defaults the image is clean.

    Attributes:
        noise_std: per-pixel Gaussian sensor noise (standard deviation, 0-255 units).
        vignetting: darkening at the image corners, as a fraction in [0, 1).
        light_gradient: strength of a linear illumination gradient across the image
            (fraction of the background), direction drawn from the seed.
        light_jitter: relative random change of each light's intensity, in [0, 1).
    """

    noise_std: float = 0.0
    vignetting: float = 0.0
    light_gradient: float = 0.0
    light_jitter: float = 0.0

    def __post_init__(self) -> None:
        check_range("noise_std", self.noise_std, 0.0, 100.0)
        check_range("vignetting", self.vignetting, 0.0, 0.95)
        check_range("light_gradient", self.light_gradient, 0.0, 0.9)
        check_range("light_jitter", self.light_jitter, 0.0, 0.9)

    @classmethod
    def noisy(cls) -> ImageOptions:
        """The ``--noise`` preset: realistic sensor noise, vignetting and uneven light."""
        return cls(noise_std=3.0, vignetting=0.25, light_gradient=0.12, light_jitter=0.1)
