"""Systematic errors of the measurement chain and the medium the scanner images through.

A real chain does not know its own static transforms: the image-to-transducer calibration, the pixel
scale and the holder offsets written into a PLUS configuration are estimates. :class:`ChainErrors` draws
those estimates from the truth for one scan (one seed = one set-up: a new calibration, a new mounting),
adds the residual of the temporal calibration between the image and tracker streams, and says how far
the medium's speed of sound differs from the 1540 m/s the scanner assumes. The tracker models carry their
own precision and accuracy (:mod:`.trackers`, :mod:`.robot`).

Every default is written here once, with its source in :mod:`.parameters` (docs/simulation.md lists them):
a source without a published magnitude is off (0) by default.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.spatial.transform import Rotation

from USQA3DLib.errors import SettingsError
from USQA3DLib.settings import Settings


#: Speed of sound (m/s) a B-mode scanner assumes when it converts echo time into depth.
SCANNER_SPEED_M_S = 1540.0

#: Marczak (1997) polynomial for pure water, c(T) m/s with T in deg C, valid 0-95 deg C.
_MARCZAK = (1402.385, 5.038813, -5.799136e-2, 3.287156e-4, -1.398845e-6, 2.787860e-9)


def water_speed_m_s(temperature_c: float) -> float:
    """Speed of sound in pure water (m/s) at ``temperature_c`` (deg C), Marczak 1997 (0-95 deg C)."""
    if not 0.0 <= temperature_c <= 95.0:
        raise SettingsError(f"water temperature must be within 0-95 deg C (Marczak's fit), got {temperature_c}")
    return float(sum(c * temperature_c ** k for k, c in enumerate(_MARCZAK)))


@dataclasses.dataclass(frozen=True)
class MediumSettings(Settings):
    """The media between the probe and the targets.

    Attributes:
        water_temperature_c: temperature (deg C) of the water stand-off, which sets its speed of sound.
        agar_speed_m_s: speed of sound (m/s) of the agar (IEC agar with glycerol, measured at 21 deg C).
        inclusion_speed_m_s: speed of sound (m/s) of the inclusions' filling; None = the agar's (no
            refraction at their walls, so no edge shadows).
        inclusion_attenuation_db_per_cm_mhz: attenuation slope (dB/(cm MHz)) inside the inclusions; None =
            the agar's (no posterior enhancement).
    """

    water_temperature_c: float = 21.0
    agar_speed_m_s: float = 1547.4
    inclusion_speed_m_s: float | None = None
    inclusion_attenuation_db_per_cm_mhz: float | None = None

    def __post_init__(self) -> None:
        water_speed_m_s(self.water_temperature_c)
        for name in ("agar_speed_m_s", "inclusion_speed_m_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and 1000.0 <= value <= 2500.0):
                raise SettingsError(f"MediumSettings.{name} must be within 1000-2500 m/s, got {value}")
        value = self.inclusion_attenuation_db_per_cm_mhz
        if value is not None and not (math.isfinite(value) and value >= 0.0):
            raise SettingsError(f"MediumSettings.inclusion_attenuation_db_per_cm_mhz must be >= 0, got {value}")

    @property
    def water_speed(self) -> float:
        """Speed of sound in the water stand-off (m/s)."""
        return water_speed_m_s(self.water_temperature_c)


@dataclasses.dataclass(frozen=True)
class ChainErrors(Settings):
    """Magnitudes of the chain's systematic errors; 0 switches a source off.

    Attributes:
        calibration_mm: RMS 3D error (mm) over the field of view of the image-to-transducer calibration
            written into the configuration (half from its translation, half from its rotation).
        holder_mm: RMS 3D translation error (mm) of each holder offset (TransducerToFlange, MarkerToTransducer,
            EMSensorToTransducer) as written, against the true mounting.
        holder_deg: RMS rotation error (deg) of each holder offset.
        pixel_scale: RMS relative error of each written pixel size (lateral, axial), e.g. 0.01 = 1 %.
        speed_of_sound: scale of the speed-of-sound mismatch between the media (MediumSettings) and the
            scanner's 1540 m/s: 1 = as the media are, 0 = every medium at 1540 m/s.
        temporal_residual_s: standard deviation (s) of the offset left between the image stream and each
            tracker stream after temporal calibration (PLUS-style: the latency difference is compensated).
        refraction: scale of the beams' bending at the water/agar surface (Snell's law with the media's
            speeds as ``speed_of_sound`` leaves them): 1 = as the media are, 0 = straight beams. It acts only
            where a beam meets the surface obliquely (a tilted probe).
    """

    calibration_mm: float = 0.5
    holder_mm: float = 0.0
    holder_deg: float = 0.0
    pixel_scale: float = 0.0
    speed_of_sound: float = 1.0
    temporal_residual_s: float = 0.001
    refraction: float = 1.0

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not (math.isfinite(value) and value >= 0.0):
                raise SettingsError(f"ChainErrors.{field.name} must be a finite number >= 0, got {value!r}")

    def draw(self, seed: int, fov_width_mm: float, depth_mm: float, trackers=("robot", "optical", "em")) -> SetUp:
        """The set-up of scan ``seed``: pixel-scale and calibration errors (the calibration's RMS over a field
        of view ``fov_width_mm`` x ``depth_mm`` is ``calibration_mm``, half from translation, half from
        rotation), each tracker's holder error and temporal residual. Same seed, same set-up; a source at 0
        leaves the others' draws unchanged."""
        return _draw(self, seed, fov_width_mm, depth_mm, tuple(trackers))

    def depth_factors(self, medium: MediumSettings) -> tuple[float, float]:
        """(water, agar) displayed-depth factors: a true path of L mm shows as ``factor * L`` mm."""
        water = 1.0 + self.speed_of_sound * (SCANNER_SPEED_M_S / medium.water_speed - 1.0)
        agar = 1.0 + self.speed_of_sound * (SCANNER_SPEED_M_S / medium.agar_speed_m_s - 1.0)
        return water, agar

    def refraction_ratio(self, medium: MediumSettings) -> float:
        """c_agar / c_water of Snell's law at the stand-off's surface (sin t_agar = ratio sin t_water), with
        the speeds as ``speed_of_sound`` scales them and the deviation from 1 scaled by ``refraction``."""
        water = SCANNER_SPEED_M_S + self.speed_of_sound * (medium.water_speed - SCANNER_SPEED_M_S)
        agar = SCANNER_SPEED_M_S + self.speed_of_sound * (medium.agar_speed_m_s - SCANNER_SPEED_M_S)
        return 1.0 + self.refraction * (agar / water - 1.0)


@dataclasses.dataclass(frozen=True, eq=False)
class SetUp:
    """One set-up's draws of the chain errors (see :meth:`ChainErrors.draw`).

    Attributes:
        pixel_scale: (2,) written / true pixel size, lateral and axial.
        calibration: 4x4 rigid error in the Transducer frame: written ImageToTransducer = calibration @
            (true ImageToTransducer with the scaled pixel sizes).
        holders: {tracker: 4x4 rigid error of its holder offset}.
        time_residuals: {tracker: residual offset (s) between the image and that tracker after temporal
            calibration}.
    """

    pixel_scale: np.ndarray
    calibration: np.ndarray
    holders: dict
    time_residuals: dict


def _draw(errors: ChainErrors, seed: int, fov_width_mm: float, depth_mm: float, trackers) -> SetUp:
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 17]))
    scale = 1.0 + rng.normal(0.0, 1.0, 2) * errors.pixel_scale
    # RMS distance of the field of view from the transducer origin: x uniform on the width, y on the depth
    lever = math.sqrt(fov_width_mm ** 2 / 12.0 + depth_mm ** 2 / 3.0)
    half = errors.calibration_mm / math.sqrt(2.0)
    calibration = rigid_error(rng, half, math.degrees(half / lever))
    holders = {name: rigid_error(rng, errors.holder_mm, errors.holder_deg) for name in trackers}
    residuals = {name: float(rng.normal()) * errors.temporal_residual_s for name in trackers}
    return SetUp(scale, calibration, holders, residuals)


def rigid_error(rng: np.random.Generator, position_rms_mm: float, angle_rms_deg: float) -> np.ndarray:
    """A random rigid transform (4x4): Gaussian translation of RMS 3D length ``position_rms_mm`` and a
    rotation vector of RMS angle ``angle_rms_deg``. Always draws six numbers, so later draws do not shift."""
    translation = rng.normal(0.0, 1.0, 3) * position_rms_mm / math.sqrt(3.0)
    rotvec = rng.normal(0.0, 1.0, 3) * math.radians(angle_rms_deg) / math.sqrt(3.0)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    out[:3, 3] = translation
    return out
