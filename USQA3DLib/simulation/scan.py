"""Tracked scans of the phantom: the frame generator that ties protocol, B-mode model, trackers and clocks.

Frames and transforms (docs/simulation.md, docs/tracking.md): the Transducer frame is the Probe frame of
:mod:`.probe`; World is the robot base; the phantom stands in World at ``SceneSettings.phantom_to_world``.
Each frame carries, by PLUS name, what each selected tracker reports at the image's host timestamp
(interpolated on the tracker's own clock, so latency differences show as they do in PLUS):
``FlangeToRobotBase`` (robot), ``MarkerToOpticalCamera`` (optical), ``EMSensorToFieldGenerator`` (EM), plus the
ground truth ``TrueTransducerToPhantom`` (the exact pose when the image was acquired; its own ``TrueTransducer``
frame never meets a tracker chain, so it cannot short-cut one in a transform tree).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from USQA3DLib.errors import SimulationError
from USQA3DLib.frames import TrackedFrame, TransformStatus
from USQA3DLib.phantom.definition import Phantom
from USQA3DLib.phantom.load import load_phantom
from USQA3DLib.settings import Settings
from USQA3DLib.simulation import artefacts as artefacts_module
from USQA3DLib.simulation import timing
from USQA3DLib.transforms.poses import interpolate_poses
from USQA3DLib.simulation.bmode import BModeSettings, BModeSimulator
from USQA3DLib.simulation.capture import CaptureSettings, ScreenCapture
from USQA3DLib.simulation.chain import ChainErrors, MediumSettings
from USQA3DLib.simulation.probe import ProbeSpec
from USQA3DLib.simulation.protocol import ScanPlan, ScanProtocol, plan_scan
from USQA3DLib.simulation.robot import RobotTrackerModel, follow_trajectory, link_poses
from USQA3DLib.simulation.trackers import SCAN_CENTRE, EMTrackerModel, OpticalTrackerModel

TRACKERS = ("robot", "optical", "em")
TRUTH_NAME = "TrueTransducerToPhantom"
#: Rate (Hz) at which the true trajectory is tabulated for the trackers' clocks (exact: motion is piecewise linear).
TRAJECTORY_RATE_HZ = 250.0


def _default_phantom_to_world() -> tuple:
    """The phantom's block centre under SCAN_CENTRE (docs/tracking.md), standing on the table (z = 0),
    its long axis along World y."""
    rotation = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    centre = np.array([130.0, 40.0, 45.0])
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    matrix[:3, 3] = np.array(SCAN_CENTRE) - rotation @ centre
    matrix[2, 3] = 0.0
    return tuple(tuple(float(v) for v in row) for row in matrix)


@dataclasses.dataclass(frozen=True)
class SceneSettings(Settings):
    """Where things stand in the room.

    Attributes:
        phantom_to_world: PhantomToWorld (4x4, mm): the default puts the block centre under the trackers'
            SCAN_CENTRE, on the table, long axis along World y.
        image_latency_s: image stream latency (s) (scanner + grabber); timing.IMAGE_LATENCY_S.
        image_jitter_s: image timestamp jitter (s); timing.IMAGE_JITTER_S.
        robot_holds_probe: the UR3e moves the probe whatever tracks it, so its arm motors distort the EM
            field as they move (added to the EM model's fixed sources per sample).
    """

    phantom_to_world: tuple = dataclasses.field(default_factory=_default_phantom_to_world)
    image_latency_s: float = timing.IMAGE_LATENCY_S
    image_jitter_s: float = timing.IMAGE_JITTER_S
    robot_holds_probe: bool = True

    def __post_init__(self) -> None:
        self.require(np.shape(self.phantom_to_world) == (4, 4), "phantom_to_world", "a 4x4 matrix (mm)")
        self.require(np.isfinite(self.image_latency_s), "image_latency_s", "a finite time (s)")
        self.require(self.image_jitter_s >= 0, "image_jitter_s", ">= 0 s")


@dataclasses.dataclass(frozen=True, eq=False)
class SimulatedFrame:
    """One simulated frame with its ground truth.

    Attributes:
        frame: the TrackedFrame as a PLUS source delivers it (image uint8 (rows, cols), host timestamp,
            tracker transforms and statuses, ``TrueTransducerToPhantom``).
        truth_labels: uint8 (rows, cols): label of the inclusion at each pixel centre, 0 elsewhere.
        image_to_phantom: true ImageToPhantom (4x4): pixel (i, j, 0) -> Phantom mm, pixel size included.
        probe_to_phantom: true TransducerToPhantom (4x4, mm).
        true_time_s: when the image was acquired (s, simulation time); the timestamp adds the latency.
        lane: index of the sweep lane.
        envelope: float32 native envelope before log compression (1.0 = agar RMS speckle), or None.
    """

    frame: TrackedFrame
    truth_labels: np.ndarray
    image_to_phantom: np.ndarray
    probe_to_phantom: np.ndarray
    true_time_s: float
    lane: int
    envelope: np.ndarray | None = None

    @property
    def truth_mask(self) -> np.ndarray:
        """bool (rows, cols): inside any inclusion."""
        return self.truth_labels > 0


def _tracker_models(names: tuple[str, ...]) -> dict:
    unknown = [name for name in names if name not in TRACKERS]
    if unknown or not names:
        raise SimulationError(f"unknown tracker {unknown[0] if unknown else '(none)'!r}: "
                              f"choose from {', '.join(TRACKERS)}")
    makers = {"robot": RobotTrackerModel, "optical": OpticalTrackerModel, "em": EMTrackerModel}
    return {name: makers[name]() for name in dict.fromkeys(names)}


class ScanSimulator:
    """A whole simulated tracked scan; :meth:`frames` renders it frame by frame.

    Construction plans the motion, samples every clock and runs the tracker models (fast, no I/O);
    images are rendered lazily by :meth:`frames` / :meth:`frame`. Same arguments, same frames, bit for bit.

    Args:
        phantom: default the US-QA-3D phantom. probe, protocol, bmode, artefacts, scene: settings (defaults).
        trackers: names from TRACKERS, in order; the first is the primary one (its chain goes into the
            default configuration).
        capture: False for native frames, True (or a CaptureSettings) for 1920x1080 screen captures.
        seed: seed of everything that varies between scans (clocks, tracker noise, occlusions, image noise,
            coupling losses). The scatterer field and bubbles are fixed with the phantom.
        tracker_models: optional {name: model} replacing the default tracker models.
        errors: the chain's systematic errors (calibration, holders, pixel scale, speed of sound, temporal
            residual); default ChainErrors(). medium: the media's acoustic properties; default MediumSettings().

    Each seed is one set-up: its own image-to-transducer calibration, holder mountings and temporal
    calibration, drawn from ``errors``; the trackers' and the robot's own biases are fixed with the hardware.
    Frames carry the trackers' poses paired after temporal calibration, as PLUS pairs them once each device's
    time offset is set: at the image's host timestamp minus the latency difference, plus the residual.
    """

    def __init__(self, phantom: Phantom | None = None, probe: ProbeSpec | None = None,
                 protocol: ScanProtocol | None = None, bmode: BModeSettings | None = None,
                 artefacts: artefacts_module.ArtefactSettings | None = None, trackers=("robot",),
                 capture: bool | CaptureSettings = False, seed: int = 0, scene: SceneSettings | None = None,
                 tracker_models: dict | None = None, errors: ChainErrors | None = None,
                 medium: MediumSettings | None = None) -> None:
        self.phantom = phantom or load_phantom()
        self.errors = errors or ChainErrors()
        self.medium = medium or MediumSettings()
        self.probe = probe or ProbeSpec()
        self.protocol = protocol or ScanProtocol()
        self.scene = scene or SceneSettings()
        self.artefact_settings = artefacts or artefacts_module.ArtefactSettings()
        bmode = bmode or BModeSettings()
        bmode = dataclasses.replace(bmode, tgc_start_mm=self.protocol.water_layer_mm)
        self.bmode = BModeSimulator(self.phantom, self.probe, bmode, self.medium,
                                    self.errors.depth_factors(self.medium),
                                    self.errors.refraction_ratio(self.medium))
        self.capture = None
        if capture:
            self.capture = ScreenCapture(self.probe, capture if isinstance(capture, CaptureSettings) else None,
                                         self.protocol.frame_rate_hz)
        self.seed = int(seed)
        self.models = _tracker_models(tuple(trackers))
        self.models.update({k: v for k, v in (tracker_models or {}).items() if k in self.models})
        self.plan: ScanPlan = plan_scan(self.phantom, self.probe, self.protocol)
        self.phantom_to_world = np.asarray(self.scene.phantom_to_world, dtype=np.float64)
        seeds = np.random.SeedSequence(self.seed).spawn(4 + len(TRACKERS))
        self._noise_seed = seeds[0]
        self.true_times, self.lanes = self.plan.frame_times()
        clock = timing.DeviceClock(self.protocol.frame_rate_hz, self.scene.image_latency_s,
                                   min(self.scene.image_jitter_s, 0.2 / self.protocol.frame_rate_hz))
        self.timestamps = clock.timestamps(self.true_times, np.random.default_rng(seeds[1]))
        self.bubbles = artefacts_module.make_bubbles(self.phantom, self.artefact_settings,
                                                     self.bmode.settings.field_seed)
        self.coupling_events = artefacts_module.coupling_loss_events(
            self.plan.duration_s, self.probe.fov_width_mm, self.artefact_settings, int(seeds[2].generate_state(1)[0]))
        self.registered: dict[str, np.ndarray] = {}
        # the set-up's own draws, apart from the scan's other seeds so a source switched off changes nothing else
        self.setup = self.errors.draw(self.seed, self.probe.fov_width_mm, self.probe.depth_mm, TRACKERS)
        self.time_residuals = self.setup.time_residuals
        self.tracked = self._track(seeds[4:])

    def __len__(self) -> int:
        return len(self.true_times)

    def _track(self, seeds) -> dict[str, tuple[np.ndarray, list]]:
        """Per tracker: (matrices (N, 4, 4), statuses) at the image timestamps."""
        start, stop = -1.0, self.plan.duration_s + 1.0
        times = np.linspace(start, stop, int((stop - start) * TRAJECTORY_RATE_HZ) + 1)
        poses = self.phantom_to_world @ self.plan.poses_at(times)
        result = {}
        for (name, model), seed in zip(self.models.items(), seeds):
            rng = np.random.default_rng(seed)
            options = {}
            if name == "em" and self.scene.robot_holds_probe:
                options["moving_sources_mm"] = self._arm_motors(model, times, poses, start + 0.1, stop - 0.1)
            stream = timing.track(model, times, poses, start + 0.1, stop - 0.1, rng, **options)
            offset = self.scene.image_latency_s - model.latency_s  # what temporal calibration compensates
            result[name] = stream.at(self.timestamps - offset + self.time_residuals[name])
            if hasattr(model, "register"):
                self.registered[name] = model.register(rng)
        return result

    def _arm_motors(self, model, times, poses, start: float, stop: float) -> np.ndarray:
        """World positions (N, 5, 3) of the arm's joint motors (links 1-5) at the tracker's sample times,
        from the robot's inverse kinematics along the true trajectory: moving ferromagnetic sources."""
        samples = timing.DeviceClock.of(model).sample_times(start, stop)
        robot = self.models.get("robot", RobotTrackerModel())
        flange = robot.flange_targets(interpolate_poses(times, poses, samples))
        return link_poses(follow_trajectory(flange))[:, 1:6, :3, 3]

    def image_to_probe(self) -> np.ndarray:
        """ImageToTransducer (4x4) of the frames this simulator makes (native or capture grid)."""
        return self.capture.image_to_probe() if self.capture else self.probe.image_to_probe()

    def calibrated_image_to_probe(self) -> np.ndarray:
        """ImageToTransducer as the set-up's calibration reports it: the pixel sizes off by the drawn scale
        errors, then the calibration's rigid error in the Transducer frame (ChainErrors)."""
        matrix = self.image_to_probe().copy()
        matrix[:3, 0] *= self.setup.pixel_scale[0]
        matrix[:3, 1] *= self.setup.pixel_scale[1]
        return self.setup.calibration @ matrix

    def frame(self, index: int) -> SimulatedFrame:
        """Render frame ``index`` (0 <= index < len(self)); independent of any other frame."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame index {index} outside 0..{len(self) - 1}")
        true_time = float(self.true_times[index])
        pose = self.plan.pose_at(true_time)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 7, index]))
        bands = artefacts_module.bands_at(self.coupling_events, true_time)
        native = self.bmode.render(pose, rng, bands, self.bubbles)
        stamp = float(self.timestamps[index])
        if self.capture:
            image = self.capture.compose(native.image, index, stamp)
            labels = self.truth(index)[0]
        else:
            image, labels = native.image, native.labels
        transforms = {TRUTH_NAME: pose.copy()}
        statuses = {TRUTH_NAME: TransformStatus.OK}
        for name, (matrices, stats) in self.tracked.items():
            measured = self.models[name].transform_name
            transforms[measured] = matrices[index].copy()
            statuses[measured] = stats[index]
        fields = {"FrameNumber": str(index), "ImageStatus": "OK", "Lane": str(int(self.lanes[index]))}
        frame = TrackedFrame(image=image, timestamp=stamp, transforms=transforms, statuses=statuses, fields=fields)
        return SimulatedFrame(frame, labels, pose @ self.image_to_probe(), pose, true_time,
                              int(self.lanes[index]), native.envelope)

    def truth(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Ground truth of frame ``index`` without rendering the image: (labels uint8 (rows, cols), true
        ImageToPhantom 4x4), on the same pixel grid as :meth:`frame`."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame index {index} outside 0..{len(self) - 1}")
        pose = self.plan.pose_at(float(self.true_times[index]))
        if self.capture:
            labels = np.zeros(self.capture.settings.screen_size[::-1], np.uint8)
            col, row, width, height = self.capture.roi
            x, y = self.capture.pixel_positions()
            region = self.bmode.labels(pose, x, y)
            region[~self.probe.fov_mask(x, y)] = 0
            labels[row:row + height, col:col + width] = region
        else:
            labels = self.bmode.labels(pose)
            labels[~self.bmode.fov] = 0
        return labels, pose @ self.image_to_probe()

    def frames(self, start: int = 0, stop: int | None = None, step: int = 1) -> Iterator[SimulatedFrame]:
        """Render the frames in order (a generator: a live pipeline can stream them)."""
        for index in range(start, len(self) if stop is None else min(stop, len(self)), step):
            yield self.frame(index)

    def static_transforms(self, tracker: str | None = None) -> dict[str, np.ndarray]:
        """CoordinateDefinitions of one tracker's chain from Image to Phantom (default: the primary tracker):
        ImageToTransducer, the holder offset, the tracker's registration as a user would find it (robot:
        exact), and PhantomToWorld; ``"truth"`` gives ImageToTrueTransducer alone."""
        image_to_probe = self.image_to_probe()
        if tracker == "truth":
            return {"ImageToTrueTransducer": image_to_probe}
        image_to_probe = self.calibrated_image_to_probe()
        tracker = tracker or next(iter(self.models))
        if tracker not in self.models:
            raise SimulationError(f"tracker {tracker!r} is not simulated in this scan (have {', '.join(self.models)})")
        model = self.models[tracker]
        result = {"ImageToTransducer": image_to_probe}
        holder = self.setup.holders[tracker]
        if tracker == "robot":
            result["TransducerToFlange"] = np.asarray(model.transducer_to_flange, dtype=np.float64) @ holder
            result["RobotBaseToWorld"] = np.eye(4)
        else:
            static = model.static_transforms()
            offset = next(name for name in static if name.endswith("ToTransducer"))
            # the holder's error moves the sensor relative to the transducer: XToTransducer as written
            result[offset] = holder @ static[offset]
            result[model.static_name] = self.registered[tracker]
        result["PhantomToWorld"] = self.phantom_to_world.copy()
        return result


def simulate_scan(**options) -> Iterator[SimulatedFrame]:
    """Generator of the frames of a simulated scan; ``options`` as for :class:`ScanSimulator`."""
    yield from ScanSimulator(**options).frames()
