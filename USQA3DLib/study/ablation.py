"""Which physics moves the numbers: the demo pipeline with every error source on, then each off in turn.

For one tracker, :func:`run_ablation` simulates, segments, reconstructs and grades the scan (the demo's
pipeline, :func:`USQA3DLib.demo.reconstruct_demo_scan`) for each seed with the baseline physics (every
source at its documented default) and again with each source switched off, and reports DSC-3D, HD95 and
volume error (mean over the targets of a scan, then mean +- SD over the seeds). A source whose default is
already off (no published magnitude) gives the baseline's numbers and is marked so.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from USQA3DLib.demo import DemoSettings

#: The chain's sources every tracker shares, then each tracker's own (names of simulation.sources.SOURCES).
COMMON_SOURCES = ("calibration", "holder", "pixel-scale", "speed-of-sound", "refraction", "temporal")
TRACKER_SOURCES = {"robot": ("robot-precision", "robot-kinematics"),
                   "optical": ("optical-precision", "optical-accuracy", "registration"),
                   "em": ("em-precision", "em-accuracy", "em-distortion", "registration")}
METRICS = (("dsc", "DSC-3D"), ("hd95_mm", "HD95 (mm)"), ("volume_error_pct", "volume error (%)"))


@dataclasses.dataclass(frozen=True)
class AblationSettings:
    """What to run.

    Attributes:
        tracker: ``robot``, ``optical`` or ``em``.
        seeds: the scans (each its own set-up and noise); at least 3 for a mean +- SD.
        sources: sources to switch off one at a time; empty = the shared ones and the tracker's own.
        demo: the pipeline's settings (speed, voxel size, inclusions, reconstruction choices); its
            ``tracker`` and ``seed`` are set per run.
    """

    tracker: str = "robot"
    seeds: tuple[int, ...] = (0, 1, 2)
    sources: tuple[str, ...] = ()
    demo: DemoSettings = dataclasses.field(default_factory=DemoSettings)

    def __post_init__(self) -> None:
        from USQA3DLib.errors import UsageError
        from USQA3DLib.simulation.sources import SOURCES

        if self.tracker not in TRACKER_SOURCES:
            raise UsageError(f"AblationSettings.tracker must be one of {', '.join(TRACKER_SOURCES)}, "
                             f"got {self.tracker!r}")
        if len(self.seeds) < 1:
            raise UsageError("AblationSettings.seeds: at least one seed")
        for source in self.sources:
            if source not in SOURCES:
                raise UsageError(f"unknown error source {source!r}: choose from {', '.join(SOURCES)}")
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        object.__setattr__(self, "sources", tuple(self.sources) or COMMON_SOURCES + TRACKER_SOURCES[self.tracker])


@dataclasses.dataclass(frozen=True)
class AblationRow:
    """One configuration: ``label`` ("baseline" or "-SOURCE"), ``off_by_default`` (the source was already
    off), per seed the target-mean of each metric (``values[metric]``, list over seeds), and how many
    targets were found of how many in each scan (``found``)."""

    label: str
    off_by_default: bool
    values: dict
    found: list

    def mean_sd(self, metric: str) -> tuple[float, float]:
        """Mean and sample SD over the seeds (SD 0 with one seed; NaN where no target was found)."""
        values = np.array([v for v in self.values[metric]], dtype=np.float64)
        values = values[np.isfinite(values)]
        if values.size == 0:
            return math.nan, math.nan
        return float(values.mean()), float(values.std(ddof=1)) if values.size > 1 else 0.0


def measure_scan(demo: DemoSettings, physics=None) -> dict:
    """One scan through the demo's pipeline: {target name: {metric: value}} of the found targets, and
    ``"_found"``: (found, total)."""
    from USQA3DLib.demo import reconstruct_demo_scan
    from USQA3DLib.qa.engine import references_from_phantom, run_qa
    from USQA3DLib.qa.settings import QASettings

    volume, phantom, _ = reconstruct_demo_scan(demo, physics=physics)
    references = [r for r in references_from_phantom(phantom) if not demo.inclusions or r.name in demo.inclusions]
    result = run_qa(volume, references, QASettings(threshold=demo.threshold))
    out = {t.name: {key: float(t.agreement[key]) for key, _ in METRICS} for t in result.targets if t.found}
    out["_found"] = (sum(t.found for t in result.targets), len(result.targets))
    return out


def run_ablation(settings: AblationSettings, physics=None,
                 progress: Callable[[str], None] | None = None) -> list[AblationRow]:
    """The baseline, then each of ``settings.sources`` off, for every seed; see the module docstring."""
    from USQA3DLib.simulation.sources import SOURCES, Physics

    base = physics or Physics()
    configurations = [("baseline", base, False)]
    for source in settings.sources:
        already_off = all(base.value(name) == 0 for name in SOURCES[source][0])
        configurations.append((f"-{source}", base.without(source), already_off))
    rows = []
    for label, variant, off in configurations:
        values = {key: [] for key, _ in METRICS}
        found = []
        for seed in settings.seeds:
            if off and rows:  # the same physics as the baseline: the same numbers
                continue
            demo = dataclasses.replace(settings.demo, tracker=settings.tracker, seed=seed)
            scan = measure_scan(demo, variant)
            found.append(scan.pop("_found"))
            for key, _ in METRICS:
                values[key].append(float(np.mean([t[key] for t in scan.values()])) if scan else math.nan)
            if progress is not None:
                progress(f"{label} seed {seed}: " + ", ".join(
                    f"{name} {values[key][-1]:.3f}" for key, name in METRICS))
        if off:
            values, found = rows[0].values, rows[0].found
        rows.append(AblationRow(label, off, values, found))
    return rows


def table(rows: list[AblationRow], settings: AblationSettings) -> str:
    """The ablation as a Markdown table: mean +- SD over the seeds, and the change from the baseline."""
    base = {key: rows[0].mean_sd(key)[0] for key, _ in METRICS}
    header = "| configuration | " + " | ".join(name for _, name in METRICS) + " | found | change of DSC-3D / HD95 |"
    demo = settings.demo
    angles = (f"axial {demo.axial_angle_deg:g} deg, lateral {demo.lateral_angle_deg:g} deg, "
              if demo.axial_angle_deg or demo.lateral_angle_deg else "")
    lines = [f"Tracker {settings.tracker}, seeds {', '.join(map(str, settings.seeds))}, "
             f"{settings.demo.speed_mm_s:g} mm/s, {angles}{settings.demo.spacing_mm:g} mm voxels, "
             f"targets: {', '.join(settings.demo.inclusions) or 'all'}.", "",
             header, "|" + "---|" * (len(METRICS) + 3)]
    for row in rows:
        cells = []
        for key, _ in METRICS:
            mean, sd = row.mean_sd(key)
            digits = 3 if key == "dsc" else 2
            cells.append(f"{mean:.{digits}f} ± {sd:.{digits}f}")
        found = f"{sum(f for f, _ in row.found)}/{sum(t for _, t in row.found)}"
        if row.label == "baseline":
            change = "—"
        elif row.off_by_default:
            change = "off by default (no source)"
        else:
            change = (f"{row.mean_sd('dsc')[0] - base['dsc']:+.3f} / "
                      f"{row.mean_sd('hd95_mm')[0] - base['hd95_mm']:+.2f} mm")
        lines.append(f"| {row.label} | " + " | ".join(cells) + f" | {found} | {change} |")
    return "\n".join(lines) + "\n"


def write_table(text: str, path: str | os.PathLike) -> Path:
    """Write ``text`` atomically (a temporary file beside it, then a rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(text, encoding="utf-8")
    os.replace(temporary, path)
    return path
