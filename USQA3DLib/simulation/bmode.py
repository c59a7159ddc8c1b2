"""The B-mode image model: phantom-fixed speckle, PSF, elevation integration, attenuation, TGC, log compression.

For a probe pose ProbeToPhantom the model (1) splats every scatterer of the phantom's fixed field that
lies inside the elevation slice onto the native image grid as a complex baseband echo
``a exp(-i 2 k y) exp(-z^2 / 2 sigma_e(y)^2) (w0 / w(y)) exp(-alpha * agar path)`` (bilinearly, see
:mod:`.kernels`); (2) attenuates the columns that lost coupling; (3) adds electronic noise; (4) convolves
with the separable lateral x axial Gaussian PSF; (5) applies time-gain compensation; (6) takes the
envelope and log-compresses it to 8 bits over ``dynamic_range_db``. Anechoic inclusions hold no
scatterers, so they show only the noise; the elevation slice integrates the phantom over its thickness,
so an inclusion's edge spills into the image before the image plane reaches it.

Envelope units: 1.0 is the RMS speckle of agar at the elevation focus after TGC, i.e. 0 dB; that level is
displayed at gray ``background_gray``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from USQA3DLib.errors import SettingsError
from USQA3DLib.phantom.definition import Phantom
from USQA3DLib.settings import Settings
from USQA3DLib.simulation import kernels
from USQA3DLib.simulation.chain import MediumSettings
from USQA3DLib.simulation.probe import FWHM_PER_SIGMA, ProbeSpec

NEPER_DB = 20.0 / math.log(10.0)  # dB per neper (amplitude)
LATERAL_PSFS = ("gaussian", "sinc2")
#: sinc^2(u) = (sin(pi u) / (pi u))^2 is at half maximum at u = 0.4430: FWHM = 0.8859 x (first zero's offset).
SINC2_FWHM_PER_ZERO = 0.8859
#: The sinc^2 kernel spans this many zeros on each side (its 4th side lobe is at -50 dB).
SINC2_ZEROS = 5


@dataclasses.dataclass(frozen=True)
class BModeSettings(Settings):
    """Image-formation settings (the scanner's and the field's), every default written once.

    Attributes:
        dynamic_range_db: log-compression dynamic range (dB) mapped onto gray 0..255.
        background_gray: gray level (0..255) of the agar's RMS speckle (0 dB) after TGC.
        noise_db: RMS electronic noise (dB) relative to the agar's RMS speckle at the face, before TGC.
        tgc_db_per_cm: round-trip time-gain compensation slope (dB/cm); None = exactly the phantom
            material's nominal attenuation at the probe's centre frequency (an operator's flat TGC).
        tgc_start_mm: depth (mm) from the face where TGC starts (set to the water-layer thickness).
        field_seed: seed of the scatterer field (fixed with the phantom, not with the scan).
        speckle: render the agar's scatterer field (off leaves only added points and noise, e.g. to image
            a point target).
        surface_echo_db: echo (dB relative to the agar's RMS speckle) of the water/agar surface or the bag
            over it, a specular line across the image; None = off (no published level for this phantom).
        reverberation_db: level (dB, <= 0) of each further round trip between the probe face and that
            surface, relative to the previous echo: copies of the surface line at 2, 3, ... times its depth;
            None = off.
        reverberation_orders: how many copies of the surface line (2nd, 3rd, ... echo) are drawn.
        lateral_psf: ``"gaussian"`` (no side lobes) or ``"sinc2"``: the pulse-echo pattern of an
            unapodised aperture, sinc^2 with its first side lobes at -26.5 dB, of the same main-lobe FWHM.
        lateral_f_number: receive F-number of dynamic focusing; with it the lateral FWHM follows the
            aperture, ``0.886 lambda max(F#, depth / lateral_aperture_mm)`` (the pulse-echo sinc^2 of a
            uniform aperture: the aperture grows with depth until it fills the array), instead of the
            constant ``ProbeSpec.lateral_fwhm_mm``; None = constant (off: the scanner's F-number is not
            published).
        lateral_aperture_mm: largest active aperture (mm); None = the array's width (``fov_width_mm``).
    """

    dynamic_range_db: float = 78.0
    background_gray: float = 110.0
    noise_db: float = -65.0
    tgc_db_per_cm: float | None = None
    tgc_start_mm: float = 10.0
    field_seed: int = 20261213
    speckle: bool = True
    surface_echo_db: float | None = None
    reverberation_db: float | None = None
    reverberation_orders: int = 3
    lateral_psf: str = "gaussian"
    lateral_f_number: float | None = None
    lateral_aperture_mm: float | None = None

    def __post_init__(self) -> None:
        if not self.dynamic_range_db > 0:
            raise SettingsError(f"BModeSettings.dynamic_range_db must be > 0 dB, got {self.dynamic_range_db}")
        if not 0 <= self.background_gray <= 255:
            raise SettingsError(f"BModeSettings.background_gray must be in 0..255, got {self.background_gray}")
        if self.tgc_start_mm < 0:
            raise SettingsError(f"BModeSettings.tgc_start_mm must be >= 0 mm, got {self.tgc_start_mm}")
        if self.reverberation_db is not None and not self.reverberation_db <= 0:
            raise SettingsError(f"BModeSettings.reverberation_db must be <= 0 dB, got {self.reverberation_db}")
        if self.reverberation_orders < 0:
            raise SettingsError(f"BModeSettings.reverberation_orders must be >= 0, got {self.reverberation_orders}")
        for name in ("lateral_f_number", "lateral_aperture_mm"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise SettingsError(f"BModeSettings.{name} must be > 0, got {value}")
        if self.lateral_psf not in LATERAL_PSFS:
            raise SettingsError(f"BModeSettings.lateral_psf must be one of {', '.join(LATERAL_PSFS)}, "
                             f"got {self.lateral_psf!r}")


@dataclasses.dataclass(frozen=True, eq=False)
class BModeImage:
    """One simulated native B-mode frame.

    Attributes:
        image: uint8 (rows, columns) log-compressed B-mode image.
        labels: uint8 (rows, columns) ground truth: the label of the inclusion at each pixel centre (0 = agar
            or outside the phantom), exact for the image plane (no elevation thickness).
        envelope: float32 (rows, columns) envelope after TGC, before log compression (1.0 = agar RMS speckle).
        probe_to_phantom: the true ProbeToPhantom (4x4, mm).
        image_to_phantom: the true ImageToPhantom (4x4): ProbeToPhantom @ ImageToProbe.
    """

    image: np.ndarray
    labels: np.ndarray
    envelope: np.ndarray
    probe_to_phantom: np.ndarray
    image_to_phantom: np.ndarray


def _gaussian_kernel(sigma_px: float) -> np.ndarray:
    """Peak-1 sampled Gaussian over +-4 sigma, float32 (2 * half + 1,)."""
    half = max(1, int(math.ceil(4.0 * sigma_px)))
    offsets = np.arange(-half, half + 1, dtype=np.float64)
    return np.exp(-0.5 * (offsets / sigma_px) ** 2).astype(np.float32)


def _wall_cosine(rows_of: list, column: int, row: int, aspect: float) -> float:
    """Cosine of the angle between a vertical beam and the normal of the wall it crosses at (row, column),
    from where the neighbouring columns cross the same wall (the nearest crossing of the same kind); a
    column with no such neighbour on either side meets the wall at grazing incidence (cosine 0).
    ``aspect`` is the pixel's height over its width."""
    found = {}
    for side in (-1, 1):
        other = column + side
        if 0 <= other < len(rows_of) and len(rows_of[other]):
            nearest = int(rows_of[other][np.argmin(np.abs(rows_of[other] - row))])
            if abs(nearest - row) * aspect < 20.0:  # the same wall, not another inclusion's
                found[side] = nearest - row
    if not found:
        return 0.0
    if len(found) == 2:  # central difference of the wall's depth across the columns
        slope = (found[1] - found[-1]) / 2.0
    else:
        slope = float(next(iter(found.values())))
    slope *= aspect
    return 1.0 / math.sqrt(1.0 + slope * slope)


def _sinc2_kernel(fwhm_px: float) -> np.ndarray:
    """Peak-1 sampled sinc^2 of main-lobe FWHM ``fwhm_px`` over SINC2_ZEROS zeros each side, float32."""
    zero = fwhm_px / SINC2_FWHM_PER_ZERO
    half = max(1, int(math.ceil(SINC2_ZEROS * zero)))
    return (np.sinc(np.arange(-half, half + 1, dtype=np.float64) / zero) ** 2).astype(np.float32)


class BModeSimulator:
    """Renders B-mode frames of a phantom for probe poses; no state changes after construction, so frames
    can be rendered from several threads at once (the kernels release the GIL).

    Args:
        phantom: the phantom (its material gives density, attenuation and speed of sound).
        probe: the probe and its native grid.
        settings: image-formation settings.
        medium: the media's speeds of sound and the inclusions' attenuation (default MediumSettings()).
        depth_factors: (water, agar) displayed-depth factors of the speed-of-sound mismatch
            (:meth:`.chain.ChainErrors.depth_factors`); default (1, 1), every medium at the scanner's speed.
        refraction_ratio: c_agar / c_water of Snell's law at the stand-off's surface
            (:meth:`.chain.ChainErrors.refraction_ratio`); default 1, straight beams.
    """

    def __init__(self, phantom: Phantom, probe: ProbeSpec | None = None, settings: BModeSettings | None = None,
                 medium: MediumSettings | None = None, depth_factors: tuple[float, float] = (1.0, 1.0),
                 refraction_ratio: float = 1.0):
        self.phantom = phantom
        self.probe = probe or ProbeSpec()
        self.settings = settings or BModeSettings()
        self.medium = medium or MediumSettings()
        self.depth_factors = (float(depth_factors[0]), float(depth_factors[1]))
        self.refraction_ratio = float(refraction_ratio)
        material = phantom.material
        sx, sy = self.probe.pixel_size_mm
        wavelength = material.speed_of_sound_m_per_s / 1000.0 / self.probe.center_frequency_mhz  # mm
        self.k2 = 4.0 * math.pi / wavelength
        atten_db_per_mm = material.attenuation_db_per_cm_mhz * self.probe.center_frequency_mhz / 10.0
        self.alpha = 2.0 * atten_db_per_mm / NEPER_DB  # round trip, Np/mm
        tgc = self.settings.tgc_db_per_cm
        self.tgc_np_per_mm = (2.0 * atten_db_per_mm if tgc is None else tgc / 10.0) / NEPER_DB
        self.x, self.y = self.probe.pixel_positions()
        sigma0 = self.probe.elevation_fwhm_focus_mm / 2.0 / math.sqrt(2.0 * math.log(2.0))
        self.beam = (sigma0, self.probe.elevation_focus_mm, self.probe.elevation_rayleigh_mm) + self.depth_factors
        widest = float(self.probe.elevation_fwhm_mm(np.array([0.0, self.probe.depth_mm])).max())
        zmax = kernels.ELEVATION_CUTOFF * widest / FWHM_PER_SIGMA
        self.grid = (float(self.x[0]), sx, float(self.y[0]), sy, self.probe.half_width_max_mm, zmax)
        # the bilinear splat is a triangle of variance s^2/6 per axis: the Gaussians make up the rest
        if self.settings.lateral_psf == "sinc2":
            self.kernel_x = _sinc2_kernel(self.probe.lateral_fwhm_mm / sx)
        else:
            self.kernel_x = _gaussian_kernel(math.sqrt(max(self.probe.lateral_sigma_mm ** 2 - sx * sx / 6, 1e-6)) / sx)
        self.kernel_y = _gaussian_kernel(math.sqrt(max(self.probe.axial_sigma_mm ** 2 - sy * sy / 6, 1e-6)) / sy)
        self.incl = kernels.inclusion_arrays(phantom)
        self.bank_x = None
        if self.settings.lateral_f_number is not None:
            self.lateral_fwhm = self.lateral_fwhm_at(self.y)
            self.bank_x = self._lateral_bank(self.lateral_fwhm, sx)
        # mean echo intensity of agar at focus: density * integral of the squared PSF (pi^(3/2) sx sy se)
        self.reference_intensity = material.scatterer_density_per_mm3 * math.pi ** 1.5 * (
            self.probe.lateral_sigma_mm * self.probe.axial_sigma_mm * sigma0)
        if self.settings.lateral_psf != "gaussian":  # the side lobes carry echo power too
            self.reference_intensity *= float((self.kernel_x.astype(np.float64) ** 2).sum()) * sx / (
                math.sqrt(math.pi) * self.probe.lateral_sigma_mm)
        gain_db = self.tgc_np_per_mm * NEPER_DB * np.maximum(self.y - self.settings.tgc_start_mm, 0.0)
        self.tgc_gain = (10.0 ** (gain_db / 20.0) / math.sqrt(self.reference_intensity)).astype(np.float32)
        noise_rms = 10.0 ** (self.settings.noise_db / 20.0) * math.sqrt(self.reference_intensity)
        power = float((self.kernel_x.astype(np.float64) ** 2).sum() * (self.kernel_y.astype(np.float64) ** 2).sum())
        self.noise_sigma = noise_rms / math.sqrt(2.0 * power)
        self.fov = self.probe.fov_mask()
        # one scatterer per cell of a jittered grid: positions are random but never cluster, so the speckle
        # is fully developed (Rayleigh) at a density that still renders in real time
        self.cell_mm = material.scatterer_density_per_mm3 ** (-1.0 / 3.0)
        rows, cols = self.probe.shape
        # made here, not on first use: frames may be rendered from several threads at once
        self._noise_bank = np.random.default_rng(self.settings.field_seed + 1).standard_normal(
            (2, 2 * rows, 2 * cols), dtype=np.float32) * np.float32(self.noise_sigma)

    def lateral_fwhm_at(self, depth_mm) -> np.ndarray:
        """Lateral FWHM (mm) at each depth (mm): the constant ``lateral_fwhm_mm`` or, with
        ``lateral_f_number``, ``0.886 lambda max(F#, depth / aperture)``."""
        depth = np.asarray(depth_mm, dtype=np.float64)
        f_number = self.settings.lateral_f_number
        if f_number is None:
            return np.full(depth.shape, self.probe.lateral_fwhm_mm)
        aperture = self.settings.lateral_aperture_mm or self.probe.fov_width_mm
        wavelength = self.phantom.material.speed_of_sound_m_per_s / 1000.0 / self.probe.center_frequency_mhz
        return SINC2_FWHM_PER_ZERO * wavelength * np.maximum(f_number, np.maximum(depth, 0.0) / aperture)

    def _lateral_bank(self, fwhm_mm: np.ndarray, sx: float) -> np.ndarray:
        """Per-row lateral kernels (rows, odd width), peak 1, padded to the widest."""
        kernels_ = []
        for fwhm in fwhm_mm:
            if self.settings.lateral_psf == "sinc2":
                kernels_.append(_sinc2_kernel(fwhm / sx))
            else:
                sigma = fwhm / FWHM_PER_SIGMA
                kernels_.append(_gaussian_kernel(math.sqrt(max(sigma * sigma - sx * sx / 6, 1e-6)) / sx))
        width = max(len(k) for k in kernels_)
        bank = np.zeros((len(kernels_), width), np.float32)
        for j, kernel in enumerate(kernels_):
            start = (width - len(kernel)) // 2
            bank[j, start:start + len(kernel)] = kernel
        return bank

    def refraction(self, probe_to_phantom: np.ndarray) -> np.ndarray:
        """The refracted beams of a pose, as :func:`.kernels.along_beams` reads them (float64 (13,); all
        zeros = straight beams).

        The beams leave the face along the probe's axial axis through the water and bend at the block's flat
        top by Snell's law, ``sin t_agar = (c_agar / c_water) sin t_water`` (the vector form: the tangential
        part of the direction scales by the ratio). The scanner still draws each echo on the straight line at
        its time-of-flight depth, so agar seen under an oblique surface is displaced in the image. Straight
        where the ratio is 1, where the face is in the agar or the beams never meet the surface, and past
        the critical angle (no beam enters the agar; beyond any tilt a scan uses).
        """
        bend = np.zeros(kernels.BEND_SIZE)
        matrix = np.asarray(probe_to_phantom, dtype=np.float64)
        down = -matrix[2, 1]
        if self.refraction_ratio == 1.0 or down <= 1e-9:
            return bend
        w0 = (matrix[2, 3] - float(self.phantom.block_size_mm[2])) / down
        if w0 <= 0.0:
            return bend
        normal = -matrix[2, :3]  # into the agar, in Probe coordinates
        axial = np.array([0.0, 1.0, 0.0])
        tangential = self.refraction_ratio * (axial - down * normal)
        sin2 = float(tangential @ tangential)
        if sin2 >= 1.0:
            return bend
        direction = tangential + math.sqrt(1.0 - sin2) * normal
        slope = matrix[2, 0] / down
        e1 = np.array([1.0, slope, 0.0])
        plane_normal = np.cross(e1, direction)
        plane_normal /= np.linalg.norm(plane_normal)
        bend[0], bend[1], bend[2] = 1.0, w0, slope
        bend[3:12] = np.linalg.inv(np.column_stack([e1, direction, plane_normal])).ravel()
        bend[12] = float(np.linalg.norm(direction - axial)) * self.probe.depth_mm
        return bend

    def _near(self, matrix: np.ndarray, margin_mm: float) -> tuple[np.ndarray, ...]:
        """The packed inclusions whose bounding sphere comes within ``margin_mm`` of the image plane."""
        centres, radii = self.incl[3], self.incl[5]
        distance = np.abs((centres - matrix[:3, 3]) @ matrix[:3, 2])
        keep = distance <= radii + margin_mm
        return tuple(np.ascontiguousarray(array[keep]) for array in self.incl)

    @property
    def shape(self) -> tuple[int, int]:
        """Native image shape (rows, columns)."""
        return self.probe.shape

    def baseband(self, probe_to_phantom: np.ndarray, rng: np.random.Generator | None = None,
                 coupling_bands=(), points=None) -> tuple[np.ndarray, np.ndarray]:
        """Raw complex echoes before the PSF: (re, im) float32 (rows, columns).

        ``coupling_bands`` are (lateral centre mm, width mm, loss dB) of columns that lost contact;
        ``points`` is an optional ((n, 3) Phantom points, (n,) amplitudes relative to agar RMS) of bright
        point scatterers (bubbles, wires). ``rng`` draws the electronic noise; None = no noise.
        """
        matrix = np.ascontiguousarray(probe_to_phantom, dtype=np.float64)
        rows, cols = self.shape
        re = np.zeros((rows, cols), np.float32)
        im = np.zeros((rows, cols), np.float32)
        material = self.phantom.material
        block = np.asarray(self.phantom.block_size_mm, dtype=np.float64)
        bend = self.refraction(matrix)
        if self.settings.speckle:
            kernels.splat_field(matrix, block, float(block[2]), int(self.settings.field_seed),
                                material.scatterer_density_per_mm3, self.cell_mm, self.grid, self.beam,
                                self.k2, self.alpha, self._near(matrix, self.grid[5] + self.cell_mm + bend[12]),
                                bend, re, im)
        if points is not None and len(points[0]):
            amplitudes = np.asarray(points[1], np.float64) * math.sqrt(self.reference_intensity)
            kernels.splat_points(matrix, np.ascontiguousarray(points[0], np.float64), amplitudes, self.grid,
                                 self.beam, self.k2, self.alpha, float(block[2]), bend, re, im)
        self._add_surface(matrix, re, im)
        for centre, width, loss_db in coupling_bands:
            columns = np.abs(self.x - centre) <= width / 2.0
            factor = np.float32(10.0 ** (-abs(loss_db) / 20.0))
            re[:, columns] *= factor
            im[:, columns] *= factor
        if rng is not None and self.noise_sigma > 0:
            # white Gaussian noise: a window at a random offset in a fixed bank twice the image size
            # (drawing 2 x rows x cols normals per frame would cost as much as the rest of the image)
            dj, di = int(rng.integers(0, rows)), int(rng.integers(0, cols))
            re += self._noise_bank[0, dj:dj + rows, di:di + cols]
            im += self._noise_bank[1, dj:dj + rows, di:di + cols]
        return re, im

    def transmission(self, probe_to_phantom: np.ndarray) -> np.ndarray | None:
        """Round-trip amplitude gain (float32 (rows, columns)) of the path through the inclusions above each
        pixel of a beam line, or None where the inclusions are acoustically the agar (the default). It
        multiplies the beamformed echo (after the PSF), so a streak is as narrow as the wall's tangent zone.

        Posterior enhancement: the path inside inclusions is attenuated at the inclusions' slope, not the
        agar's the TGC compensates, so the agar below them is brighter by ``exp((alpha_agar - alpha_incl) L)``.
        Edge shadows: each wall a beam (straight down its column) crosses passes ``1 - R^2`` of the echo both
        ways, with the oblique-incidence pressure reflection coefficient of two fluids of equal density
        ``R = (Z2 cos ti - Z1 cos tt) / (Z2 cos ti + Z1 cos tt)``, Snell's ``sin tt = c2 / c1 sin ti``,
        and total reflection past the critical angle; near a curved wall's tangent ``R -> -1``, so thin
        dark streaks run down from the tangent points. Refraction's bending of the beam is not modelled.
        """
        medium = self.medium
        speed = medium.inclusion_speed_m_s
        slope = medium.inclusion_attenuation_db_per_cm_mhz
        if speed is None and slope is None:
            return None
        labels = self.labels(probe_to_phantom)
        inside = labels > 0
        if not inside.any():
            return None
        sx, sy = self.probe.pixel_size_mm
        log_gain = np.zeros(inside.shape, np.float64)
        if slope is not None:
            alpha_incl = 2.0 * slope * self.probe.center_frequency_mhz / 10.0 / NEPER_DB  # round trip Np/mm
            path = np.cumsum(inside, axis=0, dtype=np.float64) * sy  # mm of inclusion above each pixel
            log_gain += (self.alpha - alpha_incl) * path
        agar_speed = medium.agar_speed_m_s
        if speed is not None and speed != agar_speed:
            entering = np.zeros_like(inside)
            leaving = np.zeros_like(inside)
            entering[1:] = inside[1:] & ~inside[:-1]
            leaving[1:] = ~inside[1:] & inside[:-1]
            factor = np.ones(inside.shape, np.float64)
            for crossing, (c1, c2) in ((entering, (agar_speed, speed)), (leaving, (speed, agar_speed))):
                rows_of = [np.flatnonzero(crossing[:, i]) for i in range(crossing.shape[1])]
                for i, rows in enumerate(rows_of):
                    for j in rows:
                        cos_in = _wall_cosine(rows_of, i, int(j), sy / sx)
                        sin_t = c2 / c1 * math.sqrt(max(1.0 - cos_in * cos_in, 0.0))
                        if sin_t >= 1.0:  # total reflection
                            factor[j, i] = 0.0
                            continue
                        cos_t = math.sqrt(1.0 - sin_t * sin_t)
                        reflect = (c2 * cos_in - c1 * cos_t) / max(c2 * cos_in + c1 * cos_t, 1e-12)
                        factor[j, i] = 1.0 - reflect * reflect
            log_gain += np.cumsum(np.log(np.maximum(factor, 1e-6)), axis=0)
        return np.exp(log_gain).astype(np.float32)

    def surface_depths(self, probe_to_phantom: np.ndarray) -> np.ndarray:
        """Displayed depth (mm) of the block's top surface under each image column (columns,), the water
        path along the beam times the water's displayed-depth factor; NaN where the beam never meets it."""
        matrix = np.asarray(probe_to_phantom, dtype=np.float64)
        down = -matrix[2, 1]
        if down <= 1e-9:
            return np.full(self.x.shape, np.nan)
        water = (matrix[2, 3] + matrix[2, 0] * self.x - float(self.phantom.block_size_mm[2])) / down
        return np.where(water > 0, water * self.depth_factors[0], np.nan)

    def _add_surface(self, matrix: np.ndarray, re: np.ndarray, im: np.ndarray) -> None:
        """The surface's specular echo and its reverberations in the water layer (BModeSettings), in place."""
        level = self.settings.surface_echo_db
        if level is None:
            return
        depths = self.surface_depths(matrix)
        amplitude = 10.0 ** (level / 20.0) * math.sqrt(self.reference_intensity) / float(self.kernel_x.sum())
        orders = 1 + (self.settings.reverberation_orders if self.settings.reverberation_db is not None else 0)
        step = 10.0 ** ((self.settings.reverberation_db or 0.0) / 20.0)
        x0, sx, y0, sy = self.grid[:4]
        rows = re.shape[0]
        columns = np.nonzero(np.isfinite(depths))[0]
        for order in range(1, orders + 1):
            shown = order * depths[columns]
            fj = (shown - y0) / sy
            j0 = np.floor(fj).astype(np.int64)
            frac = fj - j0
            phase = -self.k2 * shown
            value = amplitude * step ** (order - 1)
            for offset, weight in ((0, 1.0 - frac), (1, frac)):
                j = j0 + offset
                ok = (j >= 0) & (j < rows)
                re[j[ok], columns[ok]] += (value * weight[ok] * np.cos(phase[ok])).astype(np.float32)
                im[j[ok], columns[ok]] += (value * weight[ok] * np.sin(phase[ok])).astype(np.float32)

    def envelope(self, probe_to_phantom: np.ndarray, rng: np.random.Generator | None = None,
                 coupling_bands=(), points=None) -> np.ndarray:
        """Envelope after PSF and TGC, float32 (rows, columns), 1.0 = agar RMS speckle at the focus."""
        re, im = self.baseband(probe_to_phantom, rng, coupling_bands, points)
        out_re, out_im, tmp_re, tmp_im = (np.empty_like(re) for _ in range(4))
        if self.bank_x is None:
            kernels.separable_filter(re, im, self.kernel_x, self.kernel_y, out_re, out_im, tmp_re, tmp_im)
        else:
            kernels.separable_filter_rows(re, im, self.bank_x, self.kernel_y, out_re, out_im, tmp_re, tmp_im)
        # the path above a depth acts on the beam line through it: after beamforming, before detection
        gain = self.transmission(probe_to_phantom)
        if gain is not None:
            out_re *= gain
            out_im *= gain
        kernels.envelope_tgc(out_re, out_im, self.tgc_gain, self.fov, tmp_re)
        return tmp_re

    def compress(self, envelope: np.ndarray) -> np.ndarray:
        """Log compression: gray = background_gray + 255 * 20 log10(envelope) / dynamic_range, clipped -> uint8."""
        envelope = np.ascontiguousarray(envelope, dtype=np.float32)
        out = np.empty(envelope.shape, np.uint8)
        kernels.log_compress(envelope, float(self.settings.background_gray),
                             255.0 / self.settings.dynamic_range_db * 20.0, out)
        return out

    def labels(self, probe_to_phantom: np.ndarray, x: np.ndarray | None = None,
               y: np.ndarray | None = None) -> np.ndarray:
        """Exact ground-truth labels (uint8 (rows, columns)) of the pixel centres at Probe (x[i], y[j], 0)."""
        x = self.x if x is None else np.asarray(x, np.float64)
        y = self.y if y is None else np.asarray(y, np.float64)
        out = np.zeros((len(y), len(x)), np.uint8)
        matrix = np.ascontiguousarray(probe_to_phantom, np.float64)
        codes, labels, rots, centres, dims, radii = self._near(matrix, 1e-6)
        if len(codes):
            kernels.label_plane(matrix, x, y, codes, labels, rots, centres, dims, radii, out)
        return out

    def render(self, probe_to_phantom: np.ndarray, rng: np.random.Generator | None = None,
               coupling_bands=(), points=None) -> BModeImage:
        """A complete frame: image, exact labels (outside the field of view: 0), envelope and true poses."""
        matrix = np.asarray(probe_to_phantom, dtype=np.float64)
        envelope = self.envelope(matrix, rng, coupling_bands, points)
        labels = self.labels(matrix)
        labels[~self.fov] = 0
        return BModeImage(self.compress(envelope), labels, envelope, matrix.copy(),
                          matrix @ self.probe.image_to_probe())
