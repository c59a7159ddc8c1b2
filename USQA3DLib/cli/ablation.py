"""``usqa3d ablation``: which error source moves DSC-3D, HD95 and volume error, and how far."""

from __future__ import annotations

import argparse
from pathlib import Path

from USQA3DLib.cli.options import comma_list, inclusion_names
from USQA3DLib.errors import USQA3DError, UsageError


def register(subparsers) -> None:
    """Add the ``ablation`` subcommand."""
    from USQA3DLib.cli.simulate import add_physics_arguments
    from USQA3DLib.demo import DemoSettings

    parser = subparsers.add_parser(
        "ablation", help="baseline scan with every error source on, then each off in turn: a table of DSC-3D, "
                         "HD95 and volume error",
        description="Run the demo pipeline (simulate, segment, reconstruct, QA) for each seed with the "
                    "documented physics (docs/simulation.md), then with each error source switched off in "
                    "turn, and print (and optionally write) a Markdown table of DSC-3D, HD95 and volume error, "
                    "mean ± SD over the seeds. --off/--error/--set change the baseline.")
    parser.add_argument("--tracker", default="robot", choices=("robot", "optical", "em"),
                        help="whose poses reconstruct the volume (default robot)")
    parser.add_argument("--seeds", default="0,1,2", metavar="LIST", help="comma-separated seeds (default 0,1,2)")
    parser.add_argument("--sources", default="", metavar="NAMES",
                        help="sources to switch off one at a time (default: the shared ones and the tracker's)")
    parser.add_argument("--inclusions", default="", metavar="NAMES",
                        help="comma-separated inclusions to sweep (default all; 'sphere' is a quick run)")
    parser.add_argument("--speed", type=float, default=DemoSettings.speed_mm_s, metavar="MM_S",
                        help=f"sweep speed (default {DemoSettings.speed_mm_s:g} mm/s)")
    parser.add_argument("--axial-angle", type=float, default=DemoSettings.axial_angle_deg, metavar="DEG",
                        help=f"probe rotation about its axial axis (default {DemoSettings.axial_angle_deg:g} deg)")
    parser.add_argument("--lateral-angle", type=float, default=DemoSettings.lateral_angle_deg, metavar="DEG",
                        help=f"probe tilt about its lateral axis (default {DemoSettings.lateral_angle_deg:g} deg)")
    parser.add_argument("--spacing", type=float, default=DemoSettings.spacing_mm, metavar="MM",
                        help=f"reconstruction voxel size (default {DemoSettings.spacing_mm:g} mm)")
    parser.add_argument("-o", "--output", type=Path, default=None, help="also write the table to this file")
    parser.add_argument("--quiet", action="store_true", help="do not print each run as it finishes")
    add_physics_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the ablation and print the table."""
    import dataclasses

    from USQA3DLib.study.ablation import AblationSettings, run_ablation, table, write_table
    from USQA3DLib.cli.simulate import physics_of
    from USQA3DLib.demo import DemoSettings
    from USQA3DLib.phantom import load_phantom

    if not args.speed > 0 or not args.spacing > 0:
        raise UsageError("--speed and --spacing must be positive")
    try:
        seeds = tuple(int(s) for s in comma_list(args.seeds))
    except ValueError:
        raise UsageError(f"--seeds: expected comma-separated integers, got {args.seeds!r}") from None
    inclusions = inclusion_names(args.inclusions, load_phantom())
    physics = physics_of(args)
    try:  # DemoSettings holds the angles to the scan protocol's bounds
        demo = dataclasses.replace(DemoSettings(), speed_mm_s=args.speed, axial_angle_deg=args.axial_angle,
                                   lateral_angle_deg=args.lateral_angle, spacing_mm=args.spacing, inclusions=inclusions)
    except USQA3DError as exc:
        raise UsageError(f"--axial-angle/--lateral-angle/--speed: {exc}") from None
    settings = AblationSettings(tracker=args.tracker, seeds=seeds, sources=comma_list(args.sources), demo=demo)
    rows = run_ablation(settings, physics, progress=None if args.quiet else print)
    text = table(rows, settings)
    print(text, end="")
    if args.output is not None:
        print(f"wrote {write_table(text, args.output)}")
    return 0
