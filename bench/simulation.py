"""Benchmark: simulated B-mode frames per second, native and as 1920x1080 captures, on one core.

Measured in this process, over the same baseline-sweep poses:

(a) baseline: the same image model written in plain numpy/scipy (``support.bmode_reference``:
    scatterers of the slab's cells drawn with numpy, ``np.add.at`` splat, ``scipy.ndimage`` PSF), then log;
(b) ours, native: ``ScanSimulator.frame`` (image + exact truth + tracked transforms), 800 x 384 pixels;
(c) ours, capture: the same with ``capture=True`` (1920 x 1080 screen with overlays and truth);
(d) ours, native with every image option on that is off by default (surface line and reverberation,
    posterior enhancement and edge shadows, sinc^2 side lobes, depth-dependent lateral resolution): what
    the optional physics costs;
(e) ours, native, the probe tilted 20 deg about its lateral axis (the grid's tilt), with refraction at the
    surface (the default) and (f) without it: what bending the beams costs where it acts.

Times are the thread's CPU time (one core; numba kernels are single-threaded, OpenCV's threads are off).
Prints ms/frame, frames/s, the speed-up over the baseline and the real-time factor (frames/s over the
protocol's 25 frames/s image rate; the issue asks >= 1 native and >= 15 frames/s for captures).

    python3 bench/simulation.py [--frames 30] [--repeat 2]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
import time

import cv2
import numpy as np

# The test helpers (baselines, truth-scoring) live in Testing/support/.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "Testing"))
from USQA3DLib.simulation.protocol import ScanProtocol
from support.bmode_reference import reference_envelope
from USQA3DLib.simulation.scan import ScanSimulator
from USQA3DLib.simulation.sources import Physics

#: Every image option that is off by default (docs/simulation.md), for row (d).
ALL_OPTIONS = {"BModeSettings.surface_echo_db": 30.0, "BModeSettings.reverberation_db": -20.0,
               "BModeSettings.lateral_psf": "sinc2", "BModeSettings.lateral_f_number": 2.0,
               "MediumSettings.inclusion_speed_m_s": 1500.0, "MediumSettings.inclusion_attenuation_db_per_cm_mhz": 0.0}


def numpy_frame(sim, pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The baseline: the model in plain numpy (support.bmode_reference), then log compression."""
    return sim.bmode.compress(reference_envelope(sim.bmode, pose, rng).astype(np.float32))


def _best_ms(function, indices, repeat: int) -> float:
    """Mean over frames of the best-of-``repeat`` CPU time of this thread (ms): on a shared machine the
    wall clock also counts other processes' turns on the core, the thread's CPU time does not."""
    function(indices[0])
    best = np.full(len(indices), np.inf)
    for _ in range(repeat):
        for n, index in enumerate(indices):
            start = time.thread_time()
            function(index)
            best[n] = min(best[n], time.thread_time() - start)
    return float(best.mean() * 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--repeat", type=int, default=2)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    protocol = ScanProtocol(inclusions=("sphere",))
    native = ScanSimulator(protocol=protocol, trackers=("optical",), seed=1)
    capture = ScanSimulator(protocol=protocol, trackers=("optical",), seed=1, capture=True)
    optional = Physics().with_values(ALL_OPTIONS).simulator(protocol=protocol, trackers=("optical",), seed=1)
    tilt = ScanProtocol(inclusions=("sphere",), lateral_angle_deg=20.0)
    tilted = Physics().simulator(protocol=tilt, trackers=("optical",), seed=1)
    straight = Physics().without("refraction").simulator(protocol=tilt, trackers=("optical",), seed=1)
    tilted_indices = list(np.linspace(0, len(tilted) - 1, args.frames).astype(int))
    indices = list(np.linspace(0, len(native) - 1, args.frames).astype(int))
    rng = np.random.default_rng(0)
    results = {
        "baseline numpy model (native)": _best_ms(
            lambda i: numpy_frame(native, native.plan.pose_at(float(native.true_times[i])), rng), indices, args.repeat),
        "USQA3D native 800x384": _best_ms(native.frame, indices, args.repeat),
        "USQA3D capture 1920x1080": _best_ms(capture.frame, indices, args.repeat),
        "USQA3D native, all options on": _best_ms(optional.frame, indices, args.repeat),
        "USQA3D native, 20 deg tilt": _best_ms(tilted.frame, tilted_indices, args.repeat),
        "  the same, refraction off": _best_ms(straight.frame, tilted_indices, args.repeat),
    }
    base = results["baseline numpy model (native)"]
    rate = protocol.frame_rate_hz
    print(f"{'':32s} {'ms/frame':>9s} {'frames/s':>9s} {'vs baseline':>12s} {'x real time':>12s}")
    for name, ms in results.items():
        print(f"{name:32s} {ms:9.1f} {1e3 / ms:9.1f} {base / ms:11.1f}x {1e3 / ms / rate:11.2f}x")


if __name__ == "__main__":
    main()
