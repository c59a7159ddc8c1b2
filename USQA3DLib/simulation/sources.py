"""The simulator's physics as one value, and its error sources by name: switch each off or scale it.

:class:`Physics` holds every settings object a scan uses (probe, image model, artefacts, media, chain
errors, scene, the three tracker models); :data:`SOURCES` names the error sources of the real chain and
the parameters each scales. ``Physics().scaled("calibration", 0)`` is the default chain without the
calibration error; ``Physics().scaled("em-accuracy", 2)`` doubles the EM tracker's bias.
``Physics().with_values({"ChainErrors.holder_mm": 0.5})`` sets a parameter by its name in
:mod:`.parameters`. The CLI's ``--off``, ``--error`` and ``--set`` map onto these.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import TYPE_CHECKING

from USQA3DLib.errors import USQA3DError, UsageError

if TYPE_CHECKING:  # the classes are imported when a Physics is made: --help stays light
    from USQA3DLib.simulation.artefacts import ArtefactSettings
    from USQA3DLib.simulation.bmode import BModeSettings
    from USQA3DLib.simulation.chain import ChainErrors, MediumSettings
    from USQA3DLib.simulation.probe import ProbeSpec
    from USQA3DLib.simulation.robot import RobotTrackerModel
    from USQA3DLib.simulation.scan import SceneSettings, ScanSimulator
    from USQA3DLib.simulation.trackers import EMTrackerModel, OpticalTrackerModel

#: Error sources of the chain: name -> (parameter names it scales, what it is).
SOURCES: dict[str, tuple[tuple[str, ...], str]] = {
    "calibration": (("ChainErrors.calibration_mm",), "image-to-transducer calibration error"),
    "holder": (("ChainErrors.holder_mm", "ChainErrors.holder_deg"), "holder / CAD offset error"),
    "pixel-scale": (("ChainErrors.pixel_scale",), "pixel-scale error of the calibration"),
    "speed-of-sound": (("ChainErrors.speed_of_sound",), "speed-of-sound mismatch (water, agar vs 1540 m/s)"),
    "refraction": (("ChainErrors.refraction",), "refraction of the beams at the water/agar surface under tilt"),
    "temporal": (("ChainErrors.temporal_residual_s",), "temporal-calibration residual"),
    "robot-precision": (("RobotTrackerModel.joint_noise_rad",), "robot encoder jitter (repeatability)"),
    "robot-kinematics": (("RobotTrackerModel.kinematic_error_mm",), "robot absolute kinematic error"),
    "optical-precision": (("OpticalTrackerModel.position_precision_mm",), "optical per-sample jitter"),
    "optical-accuracy": (("OpticalTrackerModel.position_accuracy_mm",), "optical correlated bias"),
    "em-precision": (("EMTrackerModel.position_precision_mm", "EMTrackerModel.orientation_precision_deg"),
                     "EM per-sample jitter"),
    "em-accuracy": (("EMTrackerModel.position_accuracy_mm", "EMTrackerModel.orientation_accuracy_deg"),
                    "EM correlated bias"),
    "em-distortion": (("EMTrackerModel.distortion_mm", "EMTrackerModel.distortion_deg"),
                      "EM field distortion by the robot"),
    "registration": (("OpticalTrackerModel.registration_fle_mm", "EMTrackerModel.registration_fle_mm"),
                     "tracker-to-world fiducial registration error"),
}

def _default(module: str, name: str):
    """A dataclass field whose default is ``module.name()``, imported when first needed."""
    return dataclasses.field(default_factory=lambda: getattr(
        importlib.import_module(f"USQA3DLib.simulation.{module}"), name)())


#: Settings class name -> attribute of Physics.
_OWNERS = {"ProbeSpec": "probe", "BModeSettings": "bmode", "ArtefactSettings": "artefacts",
           "MediumSettings": "medium", "ChainErrors": "errors", "SceneSettings": "scene",
           "RobotTrackerModel": "robot", "OpticalTrackerModel": "optical", "EMTrackerModel": "em"}


@dataclasses.dataclass(frozen=True)
class Physics:
    """Every settings object of a simulated scan; the defaults are the documented parameter set."""

    probe: ProbeSpec = _default("probe", "ProbeSpec")
    bmode: BModeSettings = _default("bmode", "BModeSettings")
    artefacts: ArtefactSettings = _default("artefacts", "ArtefactSettings")
    medium: MediumSettings = _default("chain", "MediumSettings")
    errors: ChainErrors = _default("chain", "ChainErrors")
    scene: SceneSettings = _default("scan", "SceneSettings")
    robot: RobotTrackerModel = _default("robot", "RobotTrackerModel")
    optical: OpticalTrackerModel = _default("trackers", "OpticalTrackerModel")
    em: EMTrackerModel = _default("trackers", "EMTrackerModel")

    def value(self, name: str):
        """The current value of parameter ``Class.field``."""
        owner, field = _split(name)
        return getattr(getattr(self, owner), field)

    def with_values(self, values: dict) -> Physics:
        """A copy with parameters set by name (``{"ChainErrors.holder_mm": 0.5}``); each settings class
        validates its own values."""
        result = self
        for name, value in values.items():
            owner, field = _split(name)
            try:
                changed = dataclasses.replace(getattr(result, owner), **{field: value})
            except (TypeError, ValueError, USQA3DError) as exc:
                raise UsageError(f"{name}={value!r}: {exc}") from None
            result = dataclasses.replace(result, **{owner: changed})
        return result

    def scaled(self, source: str, factor: float) -> Physics:
        """A copy with every parameter of error source ``source`` multiplied by ``factor`` (0 = off)."""
        if source not in SOURCES:
            raise UsageError(f"unknown error source {source!r}: choose from {', '.join(SOURCES)}")
        if not factor >= 0:
            raise UsageError(f"the scale of {source} must be >= 0, got {factor}")
        return self.with_values({name: self.value(name) * factor for name in SOURCES[source][0]})

    def without(self, *sources: str) -> Physics:
        """A copy with the named sources off."""
        result = self
        for source in sources:
            result = result.scaled(source, 0.0)
        return result

    def simulator(self, protocol=None, trackers=("robot",), seed: int = 0, capture=False,
                  phantom=None) -> ScanSimulator:
        """A ScanSimulator of this physics."""
        from USQA3DLib.simulation.scan import ScanSimulator

        return ScanSimulator(phantom=phantom, probe=self.probe, protocol=protocol, bmode=self.bmode,
                             artefacts=self.artefacts, trackers=trackers, capture=capture, seed=seed,
                             scene=self.scene, errors=self.errors, medium=self.medium,
                             tracker_models={"robot": self.robot, "optical": self.optical, "em": self.em})


def _split(name: str) -> tuple[str, str]:
    owner, _, field = name.partition(".")
    if owner not in _OWNERS or not field:
        raise UsageError(f"unknown parameter {name!r}: expected Class.field with Class one of {', '.join(_OWNERS)}")
    cls = type(getattr(Physics(), _OWNERS[owner]))
    if field not in {f.name for f in dataclasses.fields(cls)}:
        raise UsageError(f"unknown parameter {name!r}: {owner} has no field {field!r}")
    return _OWNERS[owner], field


def parse_value(text: str):
    """A command-line parameter value: a number, ``none``, ``true``/``false``, or the text itself."""
    lowered = text.strip().lower()
    if lowered in ("none", "off"):
        return None
    if lowered in ("true", "false"):
        return lowered == "true"
    try:
        number = float(text)
    except ValueError:
        return text.strip()
    return int(number) if number.is_integer() and "." not in text and "e" not in lowered else number


def physics_from_options(off=(), scales=(), values=()) -> Physics:
    """Physics from the CLI's ``--off SOURCE``, ``--error SOURCE=FACTOR`` and ``--set Class.field=VALUE``."""
    physics = Physics()
    for item in values:
        name, sep, text = item.partition("=")
        if not sep:
            raise UsageError(f"--set {item!r}: expected Class.field=VALUE")
        physics = physics.with_values({name.strip(): parse_value(text)})
    for item in scales:
        name, sep, text = item.partition("=")
        try:
            factor = float(text)
        except ValueError:
            factor = None
        if not sep or factor is None:
            raise UsageError(f"--error {item!r}: expected SOURCE=FACTOR, e.g. calibration=2")
        physics = physics.scaled(name.strip(), factor)
    return physics.without(*off)
