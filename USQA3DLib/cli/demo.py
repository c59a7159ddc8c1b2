"""``usqa3d demo``: the whole platform on a simulated robotic scan (see :mod:`USQA3DLib.demo`)."""

from __future__ import annotations

import argparse
import sys

from USQA3DLib.demo import DEMO_TRACKERS, DemoSettings, run_demo
from USQA3DLib.cli.options import inclusion_names
from USQA3DLib.errors import UsageError


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "demo", help="simulate a tracked scan, segment, reconstruct, grade it and write the QA report",
        description="The whole platform on a simulated baseline scan of the US-QA-3D phantom (5 mm/s, plane "
                    "orthogonal to the long axis, the robot moving the probe): simulate, segment, reconstruct "
                    "through the chosen tracker's chain, QA with verdicts beside the paper's values, report.")
    parser.add_argument("-o", "--output", default="usqa3d-demo", metavar="DIR",
                        help="output directory (default ./usqa3d-demo; other files in it are kept)")
    parser.add_argument("--speed", type=float, default=DemoSettings.speed_mm_s, metavar="MM_S",
                        help=f"sweep speed (default {DemoSettings.speed_mm_s:g} mm/s)")
    parser.add_argument("--spacing", type=float, default=DemoSettings.spacing_mm, metavar="MM",
                        help=f"reconstruction voxel size (default {DemoSettings.spacing_mm:g} mm)")
    parser.add_argument("--inclusions", default="", metavar="NAMES",
                        help="comma-separated inclusions to sweep (default: all; one makes a quick demo)")
    parser.add_argument("--tracker", choices=(*DEMO_TRACKERS, "all"), default=DemoSettings.tracker,
                        help="whose poses reconstruct the scan; all: the three on the same frames, reported side "
                             f"by side, each in its own subfolder (default {DemoSettings.tracker})")
    parser.add_argument("--interpolation", choices=("NEAREST_NEIGHBOR", "LINEAR"), default=DemoSettings.interpolation,
                        help=f"PLUS interpolation of the reconstruction (default {DemoSettings.interpolation})")
    parser.add_argument("--compounding", choices=("MEAN", "MAXIMUM", "LATEST"), default=DemoSettings.compounding,
                        help=f"PLUS compounding mode (default {DemoSettings.compounding})")
    parser.add_argument("--threshold", type=float, default=DemoSettings.threshold, metavar="LEVEL",
                        help=f"mask level (0-255) at or above which a reconstructed voxel is target (default "
                             f"{DemoSettings.threshold:g}: every voxel a target pixel reached; 128: the midpoint)")
    parser.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
    parser.add_argument("--no-progress", action="store_true", help="do not show the progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not args.speed > 0 or not args.spacing > 0:
        raise UsageError("--speed and --spacing must be positive")
    from USQA3DLib.phantom import load_phantom

    names = inclusion_names(args.inclusions, load_phantom())
    if not 0 <= args.threshold <= 255:
        raise UsageError(f"--threshold must be within 0-255, got {args.threshold:g}")
    settings = DemoSettings(speed_mm_s=args.speed, spacing_mm=args.spacing, inclusions=names, seed=args.seed,
                            tracker=args.tracker, interpolation=args.interpolation, compounding=args.compounding,
                            threshold=args.threshold)
    run_demo(args.output, settings, show_progress=not args.no_progress and sys.stderr.isatty())
    return 0
