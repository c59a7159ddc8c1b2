"""Frames of simulated scans with ground truth, chosen and scored the same way by tests and benchmarks.

A frame is used for a 2-D accuracy figure only where its truth is defined by what the image can show:

- the inclusion's section must be the same across the elevation slice (its labels at the slice's
  +-FWHM/2 offsets cover at least ``slice_agreement`` of the in-plane section): near a cap or an end
  face the slice integrates agar and inclusion and no image shows the in-plane section;
- the section is at least ``min_area_fraction`` of the largest one in its scan;
- columns within ``band_clearance_mm`` of a lost-coupling band are left out of the score: nothing is
  imaged there, the band is trimmed, and a PSF width and the trimming margin surround it.

The simulator (:mod:`USQA3DLib.simulation`) is imported when these functions run, not at import time.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["SCANS", "StudyFrame", "simulated_frames"]

#: (inclusion, rotation about the probe's axial axis deg, tilt about its lateral axis deg) per scan:
#: every inclusion in a baseline scan and in rotated and tilted ones.
SCANS = (
    ("sphere", 0.0, 0.0), ("sphere", 90.0, 0.0), ("sphere", 0.0, 20.0),
    ("ellipsoid", 0.0, 0.0), ("ellipsoid", 45.0, 0.0), ("ellipsoid", 0.0, -20.0),
    ("cylinder", 0.0, 0.0), ("cylinder", 90.0, 0.0), ("cylinder", 30.0, 20.0),
    ("prism", 0.0, 0.0), ("prism", 45.0, -20.0), ("prism", 0.0, 20.0),
)


@dataclasses.dataclass(frozen=True, eq=False)
class StudyFrame:
    """One scored frame: ``image`` uint8 (rows, cols), ``truth`` bool (rows, cols) of ``inclusion``,
    ``columns`` bool (cols,) scored, the scan's ``protocol`` (rotation, tilt in deg), frame ``index``,
    whether a coupling band is present, and the capture's ROI (x, y, width, height)."""

    inclusion: str
    image: np.ndarray
    truth: np.ndarray
    columns: np.ndarray
    protocol: tuple[float, float]
    index: int
    banded: bool
    roi: tuple[int, int, int, int]


def _offset(pose: np.ndarray, elevation_mm: float) -> np.ndarray:
    shift = np.eye(4)
    shift[2, 3] = elevation_mm
    return pose @ shift


def _candidates(sim, label: int, slice_agreement: float, min_area_fraction: float, step: int = 6) -> np.ndarray:
    """Indices (every ``step``-th frame) whose section of ``label`` is defined across the elevation slice."""
    x, y = sim.probe.pixel_positions()
    x, y = x[::4], y[::4]  # a 0.4 mm grid is plenty to judge areas
    kept, areas = [], []
    for index in range(0, len(sim), step):
        pose = sim.plan.pose_at(float(sim.true_times[index]))
        section = sim.bmode.labels(pose, x, y) == label
        area = int(section.sum())
        if area == 0:
            continue
        # the slice's FWHM at the section's mean depth
        half = float(sim.probe.elevation_fwhm_mm(np.array([y[np.nonzero(section)[0]].mean()]))[0]) / 2.0
        across = (sim.bmode.labels(_offset(pose, half), x, y) == label) & (
            sim.bmode.labels(_offset(pose, -half), x, y) == label)
        if across.sum() >= slice_agreement * area:
            kept.append(index)
            areas.append(area)
    if not kept:
        return np.zeros(0, int)
    areas = np.array(areas)
    return np.array(kept)[areas >= min_area_fraction * areas.max()]


def simulated_frames(per_scan: int = 5, scans=SCANS, seed: int = 0, coupling_loss_rate_per_s: float = 0.5,
                     slice_agreement: float = 0.9, min_area_fraction: float = 0.5,
                     band_clearance_mm: float = 1.0) -> list[StudyFrame]:
    """``per_scan`` evenly spaced scored frames of each scan (1920x1080 captures, see the module docstring).

    ``coupling_loss_rate_per_s`` raises the simulator's rate of lost-coupling events so that bands show.
    Refraction at the water/agar surface is off: under the study's +-20 deg tilts it moves what the image
    shows up to 0.6 mm from the in-plane truth (the truth keeps the true geometry, docs/simulation.md), an
    error of the image the 3D QA measures, not one of the segmentation.
    """
    from USQA3DLib.simulation.artefacts import ArtefactSettings
    from USQA3DLib.simulation.chain import ChainErrors
    from USQA3DLib.simulation.protocol import ScanProtocol
    from USQA3DLib.simulation.scan import ScanSimulator

    frames = []
    for number, (name, axial, lateral) in enumerate(scans):
        sim = ScanSimulator(protocol=ScanProtocol(inclusions=(name,), axial_angle_deg=axial,
                                                  lateral_angle_deg=lateral),
                            artefacts=ArtefactSettings(coupling_loss_rate_per_s=coupling_loss_rate_per_s),
                            capture=True, seed=seed + number, trackers=("em",),  # the cheapest tracker model
                            errors=ChainErrors(refraction=0.0))
        label = sim.phantom.inclusion(name).label
        candidates = _candidates(sim, label, slice_agreement, min_area_fraction)
        if len(candidates) == 0:
            raise ValueError(f"scan of {name} at {axial} deg / {lateral} deg has no frame with a defined section")
        picks = np.unique(candidates[np.linspace(0, len(candidates) - 1, per_scan).round().astype(int)])
        x_capture, _ = sim.capture.pixel_positions()
        x0 = sim.capture.roi[0]
        for index in picks:
            made = sim.frame(int(index))
            image = made.frame.image
            columns = np.ones(image.shape[1], bool)
            time = float(sim.true_times[index])
            bands = [e for e in sim.coupling_events if e.start_s <= time < e.stop_s]
            for event in bands:
                near = np.abs(x_capture - event.centre_mm) <= event.width_mm / 2.0 + band_clearance_mm
                columns[x0:x0 + len(x_capture)][near] = False
            frames.append(StudyFrame(name, image, made.truth_labels == label, columns, (axial, lateral),
                                     int(index), bool(bands), tuple(sim.capture.roi)))
    return frames
