"""``usqa3d demo [-o DIR] [--tracker robot|optical|em|all]``: the whole platform in one command.

Simulates the baseline sweep of the US-QA-3D phantom (5 mm/s, image plane orthogonal to the phantom's long
axis; the robot moves the probe), segments every B-mode frame, reconstructs the masks in the Phantom frame
through the chosen tracker's transform chain (robot: Image -> Transducer -> Flange -> RobotBase = World <-
Phantom; optical: ... -> Marker -> OpticalCamera; EM: ... -> EMSensor -> FieldGenerator), runs the QA with
verdicts beside the paper's values and writes the report. ``all`` tracks the same frames with the three
trackers, as the paper recorded them, and reports them side by side. Frames are rendered and segmented on
worker threads (the simulator's and the segmentation's kernels release the GIL) and pasted in order, so
nothing but the volumes is held in memory.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from USQA3DLib.errors import SettingsError
from USQA3DLib.io.plus_config import DEFAULT_OUTPUT_SPACING_MM
from USQA3DLib.settings import Settings


def _demo_hole_filling() -> tuple:
    from USQA3DLib.io.plus_config import HoleFillingElement

    return (HoleFillingElement("GAUSSIAN", size=3, stdev=0.6667, minimum_known_voxels_ratio=0.125),)


#: The demo fills holes: a tracked sweep at 5 mm/s and 25 frames/s puts frames 0.2 mm apart, and an optical
#: or EM tracker's jitter and bias (0.07-0.5 mm) spread neighbouring frames apart; where frames land
#: further apart than a voxel (fine voxels, fast sweeps: 0.6 mm at 15 mm/s) whole voxel layers stay empty
#: and cut each target into slabs the QA cannot find (measured with nearest neighbour at 0.25 mm: no target
#: found for optical and EM without it). PLUS's Gaussian hole filling over the 3x3x3 neighbourhood fills
#: only voxels no pixel reached and leaves every pasted voxel as it is.
DEMO_HOLE_FILLING = _demo_hole_filling()
#: The demo reconstructs as most of PLUS's own configurations do: its default output spacing (0.5 mm,
#: io.plus_config.DEFAULT_OUTPUT_SPACING_MM), LINEAR interpolation (63 of the 76 Interpolation attributes in
#: the PLUS test data's configurations) and MEAN compounding (57 of 72), and it counts as target every voxel
#: a target pixel reached (DEMO_THRESHOLD: mask level >= 1 of 255), where a midpoint (128) would keep the
#: segmented boundary. Why: the paper's reconstruction settings could not be read, and this reading of them
#: reproduces its robot's DSC-3D, HD, volume error and fitted sphere radius together (baseline study:
#: 0.932 / 1.78 mm / +12.8 % / +0.50 mm against the paper's 0.94 / 1.79 / +11.8 / +0.48), with the
#: simulator's physics unchanged; the linear splat reaches one voxel beyond the segmented boundary, so a
#: target grows by about the voxel size, the r' = 0.5 mm of the paper's resolution ceiling. The midpoint
#: threshold at 0.25 mm with nearest neighbour gives the unbiased figures (0.974 / 1.47 mm / -2.5 % /
#: -0.09 mm): docs/reproduction.md, "The demo's reconstruction".
DEMO_INTERPOLATION = "LINEAR"
DEMO_THRESHOLD = 1.0
#: The demo's sweep runs along the Phantom's x axis (ScanProtocol's baseline, axial angle 0): the axis the QA's
#: findings read a temporal offset or elevational beam thickness along.
DEMO_SWEEP_AXIS = "x"
#: The trackers of ``tracker="all"``: the paper's three, in its order.
DEMO_TRACKERS = ("robot", "optical", "em")


@dataclasses.dataclass(frozen=True)
class DemoSettings(Settings):
    """Options of :func:`run_demo` (defaults: the baseline scan of the paper).

    Attributes:
        speed_mm_s: sweep speed (mm/s).
        axial_angle_deg: rotation (deg) of the probe about its axial axis (ScanProtocol; 0 = the baseline).
        lateral_angle_deg: tilt (deg) of the probe about its lateral axis (ScanProtocol; 0 = the baseline).
        spacing_mm: reconstruction voxel size (mm).
        inclusions: names of the inclusions whose region is swept; empty = the whole phantom.
        seed: simulation seed (same seed, same result).
        workers: threads rendering and segmenting frames (0: one per core).
        margin_mm: margin (mm) of the reconstruction box around the swept inclusions.
        threshold: mask level (of 0..255) at or above which a reconstructed voxel is target.
        tracker: whose poses the reconstruction uses: ``robot``, ``optical`` or ``em`` (the robot moves the
            probe in every case, as in the paper's set-up), or ``all``: the three on the same frames, each
            reconstructed and graded on its own, reported side by side.
        interpolation: PLUS interpolation of the demo's reconstruction.
        compounding: PLUS compounding mode of the demo's reconstruction.
        fill_holes: run PLUS hole filling after pasting.
        hole_filling: PLUS hole-filling elements, tried in order (with ``fill_holes``).
    """

    speed_mm_s: float = 5.0
    axial_angle_deg: float = 0.0
    lateral_angle_deg: float = 0.0
    spacing_mm: float = DEFAULT_OUTPUT_SPACING_MM
    inclusions: tuple[str, ...] = ()
    seed: int = 0
    workers: int = 0
    margin_mm: float = 3.0
    threshold: float = DEMO_THRESHOLD
    tracker: str = "robot"
    interpolation: str = DEMO_INTERPOLATION
    compounding: str = "MEAN"
    fill_holes: bool = True
    hole_filling: tuple = dataclasses.field(default_factory=lambda: DEMO_HOLE_FILLING)

    def __post_init__(self) -> None:
        object.__setattr__(self, "inclusions", tuple(self.inclusions))
        self.require(self.speed_mm_s > 0, "speed_mm_s", "> 0 mm/s")
        self.require(self.spacing_mm > 0, "spacing_mm", "> 0 mm")
        self.require(self.workers >= 0, "workers", ">= 0 (0: one per core)")
        self.require(self.margin_mm >= 0, "margin_mm", ">= 0 mm")
        self.require(0 <= self.threshold <= 255, "threshold", "in 0..255")
        self.require(self.tracker in (*DEMO_TRACKERS, "all"), "tracker", f"one of {', '.join(DEMO_TRACKERS)} or all")
        from USQA3DLib.io.plus_config import HoleFillingElement
        from USQA3DLib.simulation.protocol import ScanProtocol

        # the angles within the protocol's own bounds, now rather than when the scan is planned
        ScanProtocol(speed_mm_s=self.speed_mm_s, axial_angle_deg=self.axial_angle_deg,
                     lateral_angle_deg=self.lateral_angle_deg)

        # a settings file gives each element as a JSON object: the same fields as HoleFillingElement
        elements = []
        for element in self.hole_filling:
            if isinstance(element, dict):
                try:
                    element = HoleFillingElement(**element)
                except TypeError as exc:
                    raise SettingsError(f"DemoSettings.hole_filling: {exc}") from None
            self.require(isinstance(element, HoleFillingElement), "hole_filling", "HoleFillingElement objects")
            elements.append(element)
        object.__setattr__(self, "hole_filling", tuple(elements))


def reconstruction_box(phantom, simulator, inclusions: tuple[str, ...], options):
    """PLUS VolumeReconstruction settings for a simulated scan: a box around the swept ``inclusions`` in the
    Phantom frame, and a clip rectangle keeping only the image rows that can reach them (PLUS's ClipRectangle).

    ``options`` gives spacing_mm, margin_mm, interpolation, compounding, fill_holes and hole_filling (a
    :class:`DemoSettings`, or a study's reconstruction options)."""
    from USQA3DLib.io.plus_config import VolumeReconstructionSettings

    chosen = [i for i in phantom.inclusions if not inclusions or i.name in inclusions]
    low = np.min([i.bounds_mm()[0] for i in chosen], axis=0) - options.margin_mm
    high = np.max([i.bounds_mm()[1] for i in chosen], axis=0) + options.margin_mm
    size = np.ceil((high - low) / options.spacing_mm).astype(int)
    extent = (0, int(size[0]), 0, int(size[1]), 0, int(size[2]))
    face = phantom.block_size_mm[2] + simulator.protocol.water_layer_mm  # the probe face's height (mm)
    pixel = abs(simulator.image_to_probe()[1, 1])
    rows, cols = simulator.bmode.shape
    first = max(int((face - high[2]) / pixel) - 2, 0)
    last = min(int(np.ceil((face - low[2]) / pixel)) + 2, rows)
    return VolumeReconstructionSettings(
        output_spacing=(options.spacing_mm,) * 3, output_origin=tuple(float(v) for v in low),
        output_extent=extent, interpolation=options.interpolation, compounding_mode=options.compounding,
        fill_holes=options.fill_holes, hole_filling=tuple(options.hole_filling),
        reference_coordinate_frame="Phantom", image_coordinate_frame="Image",
        clip_rectangle_origin=(0, first), clip_rectangle_size=(cols, last - first))


def demo_trackers(tracker: str) -> tuple[str, ...]:
    """The trackers one demo setting names: one of TRACKERS, or all of them for ``all``."""
    return DEMO_TRACKERS if tracker == "all" else (tracker,)


def _paste(reconstructor, tree, mask, index: int, rejected, name: str) -> bool:
    """Paste one mask at its ``name`` pose through ``tree``, or count why it cannot be; True when pasted."""
    from USQA3DLib.frames import FrameRejection
    from USQA3DLib.transforms.tree import frame_pose

    pose = frame_pose(tree, mask, name)
    if isinstance(pose, FrameRejection):
        rejected.add(index, pose)
        return False
    reconstructor.add_frame(mask.image, pose)
    return True


def _tracker_frame(frame, transform_name: str):
    """The frame with one tracker's measured transform only, so that tracker's chain alone reaches the Phantom."""
    return dataclasses.replace(frame, transforms={transform_name: frame.transforms[transform_name]},
                               statuses={transform_name: frame.status(transform_name)})


def reconstruct_trackers(simulator, trackers: tuple[str, ...], settings, workers: int = 1,
                         progress: Callable[[int, int], None] | None = None) -> tuple[dict, dict]:
    """Render and segment every frame of ``simulator`` once (on ``workers`` threads) and paste each mask
    through every tracker's chain into that tracker's reconstruction (``settings``, the Phantom frame): the
    same frames seen by several trackers, as the paper recorded them. ``truth`` pastes at the true pose.

    Returns ({tracker: mask Volume}, {tracker: {"frames", "frames_used", "rejected": RejectedFrames}});
    raises NoUsableFrameError when a tracker could paste no frame.
    """
    from USQA3DLib.frames import RejectedFrames
    from USQA3DLib.reconstruction import VolumeReconstructor
    from USQA3DLib.segmentation import segment_frame
    from USQA3DLib.simulation.scan import TRUTH_NAME
    from USQA3DLib.transforms.tree import TransformTree

    chains = {}
    for tracker in trackers:
        measured = TRUTH_NAME if tracker == "truth" else simulator.models[tracker].transform_name
        chains[tracker] = (TransformTree.from_static(simulator.static_transforms(tracker)), measured,
                           VolumeReconstructor(settings, threads=1), RejectedFrames(f"simulated scan, {tracker}"))
    used = dict.fromkeys(trackers, 0)
    total = len(simulator)

    def render_and_segment(index: int):
        return segment_frame(simulator.frame(index).frame)

    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        for index, mask in enumerate(pool.map(render_and_segment, range(total))):
            for tracker, (tree, measured, reconstructor, rejected) in chains.items():
                frame = _tracker_frame(mask, measured)
                used[tracker] += _paste(reconstructor, tree, frame, index, rejected, "ImageToPhantom")
            if progress is not None:
                progress(index + 1, total)
    counts = {}
    for tracker, (_, _, _, rejected) in chains.items():
        rejected.require_usable(used[tracker], f"reconstructed with ImageToPhantom ({tracker})")
        counts[tracker] = {"frames": total, "frames_used": used[tracker], "rejected": rejected}
    return {tracker: chain[2].snapshot() for tracker, chain in chains.items()}, counts


def reconstruct_demo_scans(settings: DemoSettings, progress: Callable[[int, int], None] | None = None,
                           physics=None) -> tuple[dict, object, dict]:
    """Simulate the scan seen by every tracker of ``settings.tracker``, segment and reconstruct it per tracker;
    returns ({tracker: mask Volume in the Phantom frame}, phantom, {tracker: frame counts}).

    ``physics``: a :class:`USQA3DLib.simulation.sources.Physics` (default: the documented parameter set)."""
    from USQA3DLib.phantom import load_phantom
    from USQA3DLib.simulation.protocol import ScanProtocol
    from USQA3DLib.simulation.sources import Physics

    phantom = load_phantom()
    trackers = demo_trackers(settings.tracker)
    protocol = ScanProtocol(speed_mm_s=settings.speed_mm_s, axial_angle_deg=settings.axial_angle_deg,
                            lateral_angle_deg=settings.lateral_angle_deg, inclusions=settings.inclusions)
    simulator = (physics or Physics()).simulator(protocol=protocol, trackers=trackers, seed=settings.seed,
                                                 phantom=phantom)
    recon_settings = reconstruction_box(phantom, simulator, settings.inclusions, settings)
    volumes, counts = reconstruct_trackers(simulator, trackers, recon_settings,
                                           settings.workers or os.cpu_count() or 1, progress)
    return volumes, phantom, counts


def reconstruct_demo_scan(settings: DemoSettings, progress: Callable[[int, int], None] | None = None,
                          physics=None):
    """One tracker's :func:`reconstruct_demo_scans`: (mask Volume in the Phantom frame, phantom, frame counts)."""
    if settings.tracker == "all":
        raise SettingsError("reconstruct_demo_scan reconstructs one tracker; use reconstruct_demo_scans for 'all'")
    volumes, phantom, counts = reconstruct_demo_scans(settings, progress, physics)
    return volumes[settings.tracker], phantom, counts[settings.tracker]


def paste_masks(reconstructor, tree, masks, total: int, progress: Callable[[int, int], None] | None = None,
                name: str = "ImageToPhantom"):
    """Paste each mask frame at its ``name`` pose resolved through ``tree`` (built once, static transforms);
    unusable frames are skipped and counted. Returns (frames pasted, RejectedFrames); raises
    NoUsableFrameError when none could be pasted."""
    from USQA3DLib.frames import RejectedFrames

    used, rejected = 0, RejectedFrames("demo scan")
    for index, mask in enumerate(masks):
        used += _paste(reconstructor, tree, mask, index, rejected, name)
        if progress is not None:
            progress(index + 1, total)
    rejected.require_usable(used, f"reconstructed with {name}")
    return used, rejected


def run_demo(output: str | os.PathLike, settings: DemoSettings | None = None, show_progress: bool = True,
             say: Callable[[str], None] = print) -> Path:
    """Run the whole demo into ``output``; returns the report.html path (with ``tracker="all"``: the
    comparison page, each tracker's report in its own subfolder). Prints each stage through ``say``.

    Every file is written to a staging folder and published into ``output`` as one set at the end
    (:func:`~USQA3DLib.io.atomic.atomic_folder`): an interrupted demo leaves ``output`` as it was (absent if
    it was), and ``output`` naming a file fails before any work."""
    from USQA3DLib.io.atomic import atomic_folder, check_output_folder

    settings = settings or DemoSettings()
    out = check_output_folder(output)
    trackers = demo_trackers(settings.tracker)
    members = _demo_members(out, trackers)
    with atomic_folder(out, replaces=members, last=tuple(m for m in members if m.endswith(".html"))) as staging:
        page = _run_demo_in(staging, out, settings, trackers, show_progress, say)
    say(f"Report: {page}")
    return page


def _demo_members(out: Path, trackers: tuple[str, ...]) -> list[str]:
    """The files of an earlier demo in ``out`` that this one replaces (relative names)."""
    from USQA3DLib.qa.compare import comparison_members
    from USQA3DLib.qa.report import report_members

    folders = trackers if len(trackers) > 1 else ("",)
    members = [str(Path(folder) / name) for folder in folders
               for name in ("reconstruction.nrrd", *report_members(out / folder))]
    return members + (comparison_members() if len(trackers) > 1 else [])


def _run_demo_in(staging: Path, out: Path, settings: DemoSettings, trackers: tuple[str, ...], show_progress: bool,
                 say: Callable[[str], None]) -> Path:
    """The demo, writing into ``staging``; returns the page's path once ``staging`` is published as ``out``."""
    from tqdm import tqdm

    from USQA3DLib.qa.engine import bar_progress

    started = time.perf_counter()
    say(f"1/2 Simulating the scan ({settings.speed_mm_s:g} mm/s, tracked by {', '.join(trackers)}), segmenting and "
        f"reconstructing at {settings.spacing_mm:g} mm ...")
    bar = tqdm(unit="frame", disable=not show_progress, leave=False)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        volumes, phantom, counts = reconstruct_demo_scans(settings, progress)
    finally:
        bar.close()
    for tracker in trackers:
        say(f"    {tracker}: {counts[tracker]['frames_used']} of {counts[tracker]['frames']} frames reconstructed")
        if counts[tracker]["rejected"].total:
            say(f"    {counts[tracker]['rejected'].summary()}")
    say(f"2/2 Finding, registering, measuring the targets and writing the report "
        f"({time.perf_counter() - started:.0f} s so far) ...")
    folders = {tracker: tracker if len(trackers) > 1 else "" for tracker in trackers}
    for tracker in trackers:
        with tqdm(unit="stage", disable=not show_progress, leave=False) as bar:
            progress = bar_progress(bar, f"{tracker}: " if len(trackers) > 1 else "")
            _grade(volumes[tracker], phantom, settings, tracker, staging / folders[tracker], out / folders[tracker],
                   say, progress)
    page = "report.html"
    if len(trackers) > 1:
        from USQA3DLib.qa.compare import write_comparison

        _, lines = write_comparison([staging / folders[t] / "report.json" for t in trackers], staging,
                                    labels=list(trackers))
        page = "comparison.html"
        for line in lines:
            say(f"    {line}")
    say(f"Done in {time.perf_counter() - started:.0f} s.")
    return out / page


def _grade(volume, phantom, settings: DemoSettings, tracker: str, folder: Path, final: Path, say,
           progress: Callable[[str, int, int], None] | None = None) -> None:
    """Write the volume, grade it against the phantom (verdicts beside the paper's column for ``tracker``)
    and write its report into ``folder`` (published later as ``final``, which the report names)."""
    from USQA3DLib.io.volume import write_volume
    from USQA3DLib.qa.assessment import assess
    from USQA3DLib.qa.engine import references_from_phantom, run_qa
    from USQA3DLib.qa.report import summary_lines, write_report
    from USQA3DLib.qa.settings import QASettings

    write_volume(volume, folder / "reconstruction.nrrd")
    qa_settings = QASettings(threshold=settings.threshold, targets=settings.inclusions)
    result = run_qa(volume, references_from_phantom(phantom), qa_settings,
                    source=str(final / "reconstruction.nrrd"), progress=progress)
    assessment = assess(result, tracker=tracker, sweep_axis=DEMO_SWEEP_AXIS)
    write_report(result, folder, assessment=assessment, volume=volume)
    prefix = f"{tracker}: " if settings.tracker == "all" else ""
    for line in summary_lines(result, assessment):
        say(f"    {prefix}{line}")
