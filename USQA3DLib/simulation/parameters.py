"""Every default of the simulator with its unit and source: the one parameter set docs/simulation.md lists.

The values themselves are written once, in the settings classes (ProbeSpec, BModeSettings, ...); this
module says what each is and where it comes from, and reads the value from the class. Each entry is of one
kind:

- ``sourced``: a published figure; ``sources`` are numbers of the reference list in docs/simulation.md
  ("References") and ``where`` the section, table or page.
- ``derived``: computed from sourced figures (``note`` says how), with their sources and locations.
- ``off``: no source gives a magnitude, so the default switches the effect off (``off`` is that value).
- ``setting``: a choice of the simulated experiment, not a physical claim (geometry, protocol, display,
  seeds); ``note`` says what it is.
- ``model``: the shape of a model where no source gives one (e.g. the wavelength of a tracker's bias
  field), stated as an assumption in ``note``.
- ``compensated``: a device latency that temporal calibration removes, so only the calibration residual
  reaches the frames (ChainErrors.temporal_residual_s).

:func:`markdown_table` writes the table that docs/simulation.md holds (a test keeps the two equal).
"""

from __future__ import annotations

import dataclasses
import math

KINDS = ("sourced", "derived", "off", "setting", "model", "compensated")


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One default: ``name`` is ``Class.field`` (or ``module.CONSTANT``); see the module docstring."""

    name: str
    unit: str
    kind: str
    sources: tuple[int, ...] = ()
    where: str = ""
    note: str = ""
    off: object = None


def _p(name, unit, kind, sources=(), where="", note="", off=None) -> Parameter:
    return Parameter(name, unit, kind, tuple(sources), where, note, off)


_PROBE = "Probe figures"
PARAMETERS: tuple[Parameter, ...] = (
    # probe
    _p("ProbeSpec.fov_width_mm", "mm", "sourced", (2,), _PROBE, "field of view of the L4-20t"),
    _p("ProbeSpec.depth_mm", "mm", "setting", note="imaging depth: reaches the base layer through the water"),
    _p("ProbeSpec.pixel_size_mm", "mm", "setting", note="native image grid (800 x 384 pixels)"),
    _p("ProbeSpec.virtual_convex_deg", "deg", "off", note="the paper's virtual-convex angle could not be read",
       off=0.0),
    _p("ProbeSpec.center_frequency_mhz", "MHz", "setting", (2,), _PROBE,
       "inside the probe's 4-20 MHz band; the paper's setting could not be read"),
    _p("ProbeSpec.axial_fwhm_mm", "mm", "sourced", (2,), _PROBE, "stated axial resolution 0.25-0.5 mm"),
    _p("ProbeSpec.lateral_fwhm_mm", "mm", "sourced", (2,), _PROBE, "stated lateral resolution 0.5-1.0 mm"),
    _p("ProbeSpec.elevation_fwhm_focus_mm", "mm", "sourced", (2,), _PROBE, "stated slice 0.7-2.0 mm, 0.7 at focus"),
    _p("ProbeSpec.elevation_focus_mm", "mm", "sourced", (2,), _PROBE, "3 cm elevation focus"),
    _p("ProbeSpec.elevation_fwhm_far_mm", "mm", "sourced", (2,), _PROBE, "upper end of the stated slice"),
    _p("ProbeSpec.elevation_far_depth_mm", "mm", "setting", note="the full depth, where the upper end is reached"),
    # image formation
    _p("BModeSettings.dynamic_range_db", "dB", "setting", note="display setting of the operator"),
    _p("BModeSettings.background_gray", "gray", "setting", note="display gain of the operator"),
    _p("BModeSettings.noise_db", "dB", "setting", note="electronic noise against the agar's echo: set by the "
       "operator's gain and power, no published figure for this scanner"),
    _p("BModeSettings.tgc_db_per_cm", "dB/cm", "setting", note="None: the operator's TGC matches the attenuation"),
    _p("BModeSettings.tgc_start_mm", "mm", "setting", note="TGC starts at the water layer (set by the scan)"),
    _p("BModeSettings.field_seed", "-", "setting", note="seed of the phantom's scatterer field"),
    _p("BModeSettings.speckle", "-", "sourced", (17,), "Sect. II, Rayleigh statistics (SNR 1.91)",
       "fully developed speckle"),
    _p("BModeSettings.surface_echo_db", "dB", "off", note="no published echo level of this phantom's surface or "
       "bag"),
    _p("BModeSettings.reverberation_db", "dB", "off", note="needs the surface echo and the face's reflectance"),
    _p("BModeSettings.reverberation_orders", "-", "model", note="copies drawn when reverberation is on"),
    _p("BModeSettings.lateral_psf", "-", "off", note="'gaussian' has no side lobes; 'sinc2' (unapodised "
       "aperture, Szabo 2014 [15] Ch. 6-7) is the option: the scanner's apodisation is not published",
       off="gaussian"),
    _p("BModeSettings.lateral_f_number", "-", "off", note="None: the constant stated lateral resolution; the "
       "scanner's receive F-number is not published (0.886 lambda F#, Szabo 2014 [15] Ch. 6)"),
    _p("BModeSettings.lateral_aperture_mm", "mm", "off", note="None: the array's width, used with "
       "lateral_f_number"),
    # artefacts
    _p("ArtefactSettings.bubbles_per_inclusion", "-", "off", note="no published count", off=0),
    _p("ArtefactSettings.bubble_clearance_mm", "mm", "model", note="used when bubbles are on"),
    _p("ArtefactSettings.bubble_db", "dB", "model", note="used when bubbles are on"),
    _p("ArtefactSettings.coupling_loss_rate_per_s", "1/s", "off", note="no published rate", off=0.0),
    _p("ArtefactSettings.coupling_loss_duration_s", "s", "model", note="used when coupling losses are on"),
    _p("ArtefactSettings.coupling_loss_width_mm", "mm", "model", note="used when coupling losses are on"),
    _p("ArtefactSettings.coupling_loss_db", "dB", "model", note="used when coupling losses are on"),
    # media
    _p("chain.SCANNER_SPEED_M_S", "m/s", "sourced", (18,), "App. A, measurement accuracy 'at 1540 m/s'",
       "the speed a scanner assumes"),
    _p("chain.water_speed_m_s", "m/s", "sourced", (9,), "Eq. (1), 0-95 deg C", "Marczak polynomial"),
    _p("MediumSettings.water_temperature_c", "deg C", "sourced", (10,), "abstract: measured at 21 +- 1 deg C",
       "the laboratory temperature of the agar measurements"),
    _p("MediumSettings.agar_speed_m_s", "m/s", "sourced", (10,), "abstract: 1547.4 +- 1.4 m/s",
       "IEC agar (with glycerol)"),
    _p("MediumSettings.inclusion_speed_m_s", "m/s", "off", note="the inclusions' filling is not published; "
       "None = the agar's (no refraction)"),
    _p("MediumSettings.inclusion_attenuation_db_per_cm_mhz", "dB/(cm MHz)", "off",
       note="None = the agar's (no posterior enhancement)"),
    _p("Material.speed_of_sound_m_per_s", "m/s", "sourced", (18,), "App. A", "wavelength and depth axis"),
    _p("Material.attenuation_db_per_cm_mhz", "dB/(cm MHz)", "sourced", (10,),
       "abstract: 0.40 f + 0.0076 f^2 dB/cm (0.46 at 7.5 MHz)", "IEC agar, rounded to the IEC nominal 0.5"),
    _p("Material.scatterer_density_per_mm3", "1/mm^3", "model", (17,), "Sect. II",
       "several scatterers per resolution cell give fully developed speckle"),
    # chain
    _p("ChainErrors.calibration_mm", "mm", "sourced", (11,), "abstract: precision about 0.5 mm (shallow probe)",
       "RMS over the field of view of an N-wire calibration's error"),
    _p("ChainErrors.holder_mm", "mm", "off", note="no published tolerance of the holders", off=0.0),
    _p("ChainErrors.holder_deg", "deg", "off", note="no published tolerance of the holders", off=0.0),
    _p("ChainErrors.pixel_scale", "-", "off", note="no published pixel-scale error of the calibration", off=0.0),
    _p("ChainErrors.speed_of_sound", "-", "sourced", (9, 10), "as for the media",
       "1 = the media as published (water 1485 m/s at 21 deg C, agar 1547.4 m/s) against 1540 m/s"),
    _p("ChainErrors.refraction", "-", "derived", (9, 10, 15), "as for the media; Snell's law, Ch. 3",
       "1 = Snell's law with the media as published (c_agar / c_water = 1.0418): a 20 deg tilt bends 0.87 deg"),
    _p("ChainErrors.temporal_residual_s", "s", "sourced", (12,), "TemporalCalibrationAlgo: 1 ms sampling "
       "resolution", "residual offset after temporal calibration"),
    # scene and protocol
    _p("SceneSettings.phantom_to_world", "mm", "setting", note="the phantom under the trackers' scan centre"),
    _p("SceneSettings.image_latency_s", "s", "compensated", note="scanner + grabber delay (assumed 80 ms)"),
    _p("SceneSettings.image_jitter_s", "s", "sourced", (12,), "Temporal calibration: PC timestamping about 1 ms",
       "image timestamp jitter"),
    _p("SceneSettings.robot_holds_probe", "-", "setting", note="the UR3e moves the probe whatever tracks it"),
    _p("ScanProtocol.speed_mm_s", "mm/s", "setting", note="baseline sweep speed of the study (5 mm/s)"),
    _p("ScanProtocol.axial_angle_deg", "deg", "setting", note="baseline orientation"),
    _p("ScanProtocol.lateral_angle_deg", "deg", "setting", note="baseline orientation"),
    _p("ScanProtocol.frame_rate_hz", "Hz", "setting", note="image stream rate within 15-30 frames/s"),
    _p("ScanProtocol.water_layer_mm", "mm", "setting", note="water stand-off"),
    _p("ScanProtocol.margin_mm", "mm", "setting", note="sweep beyond the targets"),
    _p("ScanProtocol.lane_overlap_mm", "mm", "setting", note="overlap of parallel lanes"),
    _p("ScanProtocol.transit_s", "s", "setting", note="move between lanes"),
    _p("ScanProtocol.inclusions", "-", "setting", note="all targets"),
    _p("timing.IMAGE_RATE_HZ", "Hz", "setting", note="default image clock rate"),
    _p("timing.IMAGE_LATENCY_S", "s", "compensated", note="assumed scanner + grabber delay"),
    _p("timing.IMAGE_JITTER_S", "s", "sourced", (12,), "Temporal calibration: PC timestamping about 1 ms"),
    # robot
    _p("RobotTrackerModel.transducer_to_flange", "mm", "setting", note="holder geometry (CAD)"),
    _p("RobotTrackerModel.joint_noise_rad", "rad", "derived", (3,), "pose repeatability +-0.03 mm (ISO 9283)",
       "encoder noise that gives 0.03 mm RMS at the scanning pose through the arm's Jacobian"),
    _p("RobotTrackerModel.kinematic_error_mm", "mm", "sourced", (14,), "'0.2-2.0 mm before compensation'",
       "lower end of the range (low-authority source, no UR3e-specific figure found)"),
    _p("RobotTrackerModel.kinematic_seed", "-", "setting", note="the arm's own DH errors"),
    _p("RobotTrackerModel.rate_hz", "Hz", "sourced", (19,), "RTDE: 125 Hz on CB3"),
    _p("RobotTrackerModel.latency_s", "s", "compensated", note="assumed 8 ms"),
    _p("RobotTrackerModel.jitter_s", "s", "sourced", (12,), "Temporal calibration: PC timestamping about 1 ms"),
    # optical
    _p("OpticalTrackerModel.marker_to_transducer", "mm", "setting", note="holder geometry"),
    _p("OpticalTrackerModel.camera_to_world", "mm", "setting", note="cameras 1.5 m from the scan region"),
    _p("OpticalTrackerModel.position_precision_mm", "mm", "sourced", (6,), "abstract: per-plane noise SD "
       "0.02-0.07 mm", "upper end (PrimeX 22; the paper's Prime 13 is older)"),
    _p("OpticalTrackerModel.position_accuracy_mm", "mm", "sourced", (5,), "Prime 13 specifications: 3D accuracy "
       "+-0.20 mm", "not read in a stored copy this session"),
    _p("OpticalTrackerModel.marker_radius_mm", "mm", "setting", note="rigid body size; rotation figures follow"),
    _p("OpticalTrackerModel.bias_length_mm", "mm", "model", note="wavelength of the bias field (assumed: the size "
       "of the tracked region)"),
    _p("OpticalTrackerModel.bias_seed", "-", "setting", note="the tracker's own bias field"),
    _p("OpticalTrackerModel.gap_rate_hz", "1/s", "off", note="no published occlusion rate", off=0.0),
    _p("OpticalTrackerModel.gap_duration_s", "s", "model", note="used when occlusions are on"),
    _p("OpticalTrackerModel.registration_fle_mm", "mm", "derived", (5,), "Prime 13 specifications",
       "a tracked pointer's tip is located with the tracker's accuracy"),
    _p("OpticalTrackerModel.registration_fiducials", "mm", "setting", note="divots on the container"),
    _p("OpticalTrackerModel.rate_hz", "Hz", "sourced", (5,), "Prime 13 specifications: 240 FPS"),
    _p("OpticalTrackerModel.latency_s", "s", "compensated", (5,), "Prime 13 specifications: 4.2 ms",
       "camera latency"),
    _p("OpticalTrackerModel.jitter_s", "s", "derived", (12,), "Temporal calibration: about 1 ms",
       "capped at 0.2 periods of the 240 Hz clock"),
    # electromagnetic
    _p("EMTrackerModel.sensor_to_transducer", "mm", "setting", note="holder geometry"),
    _p("EMTrackerModel.field_generator_to_world", "mm", "setting", note="planar field generator beside the scan"),
    _p("EMTrackerModel.position_precision_mm", "mm", "sourced", (8,), "abstract: positional jitter 0.14 mm"),
    _p("EMTrackerModel.orientation_precision_deg", "deg", "off", note="no rotational jitter found", off=0.0),
    _p("EMTrackerModel.position_accuracy_mm", "mm", "sourced", (7,), "planar FG, cube volume, 6DOF: 0.48 mm RMS"),
    _p("EMTrackerModel.orientation_accuracy_deg", "deg", "sourced", (7,), "planar FG, cube volume, 6DOF: 0.30 deg "
       "RMS"),
    _p("EMTrackerModel.bias_length_mm", "mm", "model", note="wavelength of the bias field (assumed: the size of "
       "the tracked region)"),
    _p("EMTrackerModel.bias_seed", "-", "setting", note="the tracker's own bias field"),
    _p("EMTrackerModel.distortion_sources", "mm", "setting", note="the UR3e's base; the arm's motors move"),
    _p("EMTrackerModel.distortion_mm", "mm", "sourced", (8,), "abstract: 4.2 mm maximum error, SST 416 rod "
       "20 mm from the sensor", "anchor of the 1/r^3 fall-off"),
    _p("EMTrackerModel.distortion_deg", "deg", "off", note="no published rotation figure for the anchor", off=0.0),
    _p("EMTrackerModel.distortion_reference_mm", "mm", "sourced", (8,), "abstract: 20 mm"),
    _p("EMTrackerModel.distortion_core_mm", "mm", "off", note="point source", off=0.0),
    _p("EMTrackerModel.distortion_moment", "-", "model", note="vertical dipole moment (assumed)"),
    _p("EMTrackerModel.orientation_coupling", "-", "model", note="error direction bent towards the coil axis "
       "(assumed)"),
    _p("EMTrackerModel.measurement_volume_mm", "mm", "sourced", (7,), "planar FG cube volume (500 mm)"),
    _p("EMTrackerModel.registration_fle_mm", "mm", "derived", (7,), "0.48 mm RMS",
       "an EM pointer's tip is located with the tracker's accuracy"),
    _p("EMTrackerModel.registration_fiducials", "mm", "setting", note="divots on the container"),
    _p("EMTrackerModel.rate_hz", "Hz", "sourced", (7,), "update rate 40 Hz"),
    _p("EMTrackerModel.latency_s", "s", "compensated", note="assumed 25 ms"),
    _p("EMTrackerModel.jitter_s", "s", "sourced", (12,), "Temporal calibration: PC timestamping about 1 ms"),
    # screen capture
    _p("CaptureSettings.screen_size", "px", "setting", note="HDMI 1080p"),
    _p("CaptureSettings.image_origin", "px", "setting", note="screen layout"),
    _p("CaptureSettings.image_height_px", "px", "setting", note="screen layout"),
    _p("CaptureSettings.background_gray", "gray", "setting", note="screen layout"),
    _p("CaptureSettings.title", "-", "setting", note="screen layout"),
)


def covered_classes() -> dict[str, type]:
    """The settings classes whose every field must have an entry."""
    from USQA3DLib.phantom.definition import Material
    from USQA3DLib.simulation.artefacts import ArtefactSettings
    from USQA3DLib.simulation.bmode import BModeSettings
    from USQA3DLib.simulation.capture import CaptureSettings
    from USQA3DLib.simulation.chain import ChainErrors, MediumSettings
    from USQA3DLib.simulation.probe import ProbeSpec
    from USQA3DLib.simulation.protocol import ScanProtocol
    from USQA3DLib.simulation.robot import RobotTrackerModel
    from USQA3DLib.simulation.scan import SceneSettings
    from USQA3DLib.simulation.trackers import EMTrackerModel, OpticalTrackerModel

    classes = (ProbeSpec, BModeSettings, ArtefactSettings, MediumSettings, ChainErrors, Material, SceneSettings,
               ScanProtocol, RobotTrackerModel, OpticalTrackerModel, EMTrackerModel, CaptureSettings)
    return {cls.__name__: cls for cls in classes}


def default_value(name: str):
    """The default of ``Class.field`` (from the class) or ``module.CONSTANT``."""
    owner, field = name.split(".", 1)
    classes = covered_classes()
    if owner in classes:
        for item in dataclasses.fields(classes[owner]):
            if item.name == field:
                if item.default is not dataclasses.MISSING:
                    return item.default
                return item.default_factory()
        raise KeyError(name)
    import importlib

    value = getattr(importlib.import_module(f"USQA3DLib.simulation.{owner}"), field)
    if callable(value):  # a formula: its value at the default medium
        from USQA3DLib.simulation.chain import MediumSettings

        return value(MediumSettings().water_temperature_c)
    return value


def parameter(name: str) -> Parameter:
    """The entry of ``name``."""
    for entry in PARAMETERS:
        if entry.name == name:
            return entry
    raise KeyError(f"no simulator parameter {name!r}")


def _format(value) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple) and value and isinstance(value[0], tuple):
        return "(matrix)" if len(value) == 4 and len(value[0]) == 4 else f"({len(value)} points)"
    if isinstance(value, str) and len(value) > 24:
        return "(text)"
    if isinstance(value, float) and math.isnan(value):
        return "NaN"
    return str(value)


def markdown_table() -> str:
    """The parameter table of docs/simulation.md: parameter, default, unit, kind, sources and where / note."""
    lines = ["| Parameter | Default | Unit | Kind | Source | Where / note |", "|---|---|---|---|---|---|"]
    for entry in PARAMETERS:
        sources = ", ".join(f"[{n}]" for n in entry.sources)
        detail = "; ".join(part for part in (entry.where, entry.note) if part)
        lines.append(f"| `{entry.name}` | {_format(default_value(entry.name))} | {entry.unit} | {entry.kind} | "
                     f"{sources} | {detail} |")
    return "\n".join(lines) + "\n"
