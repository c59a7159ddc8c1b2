"""The ablation command: baseline with every source on, then each off, mean ± SD over seeds."""

from __future__ import annotations

import math

import pytest

from USQA3DLib.study.ablation import AblationRow, AblationSettings, run_ablation, table
from USQA3DLib.cli import main
from USQA3DLib.demo import DemoSettings
from USQA3DLib.errors import UsageError

QUICK = DemoSettings(inclusions=("sphere",), speed_mm_s=15.0, spacing_mm=0.75)


def test_ablation_runs_the_baseline_then_each_source_off():
    settings = AblationSettings(tracker="robot", seeds=(0, 1), sources=("holder", "robot-kinematics"), demo=QUICK)
    from USQA3DLib.simulation.sources import Physics

    physics = Physics().scaled("robot-kinematics", 10.0)  # 2 mm RMS: large enough to move the numbers
    rows = run_ablation(settings, physics)
    assert [row.label for row in rows] == ["baseline", "-holder", "-robot-kinematics"]
    baseline, holder, kinematics = rows
    assert all(found == (1, 1) for found in baseline.found)  # the sphere is found in every scan
    assert holder.off_by_default and holder.values == baseline.values  # no published holder error: off already
    assert not kinematics.off_by_default
    assert kinematics.values["dsc"] != baseline.values["dsc"]
    assert len(baseline.values["dsc"]) == 2
    text = table(rows, settings)
    assert "| baseline |" in text and "off by default" in text and "| -robot-kinematics |" in text
    mean, sd = baseline.mean_sd("dsc")
    assert 0.8 < mean <= 1.0 and sd >= 0.0


def test_mean_and_sd_over_seeds_skip_scans_that_found_nothing():
    row = AblationRow("x", False, {"dsc": [0.9, 0.92, math.nan], "hd95_mm": [1.0, 1.2, 1.4],
                                   "volume_error_pct": [1.0, 2.0, 3.0]}, [(1, 1), (1, 1), (0, 1)])
    assert row.mean_sd("dsc") == pytest.approx((0.91, 0.0141421), rel=1e-4)
    assert row.mean_sd("hd95_mm") == pytest.approx((1.2, 0.2))
    with pytest.raises(UsageError, match="tracker"):
        AblationSettings(tracker="sonar")
    with pytest.raises(UsageError, match="gremlins"):
        AblationSettings(sources=("gremlins",))
    assert "em-distortion" in AblationSettings(tracker="em").sources


@pytest.mark.parametrize("argv, message", [(["--seeds", "a,b"], "--seeds"), (["--sources", "gremlins"], "gremlins"),
                                           (["--inclusions", "cone"], "cone"), (["--speed", "0"], "--speed"),
                                           (["--lateral-angle", "75"], "lateral_angle_deg")])
def test_ablation_command_errors(capsys, argv, message):
    assert main(["ablation", "--quiet"] + argv) == 2
    assert message in capsys.readouterr().err


def test_ablation_command_scans_at_the_angles_it_is_given(monkeypatch, capsys):
    """--axial-angle and --lateral-angle reach the demo scan the ablation runs (e.g. refraction under tilt)."""
    import USQA3DLib.study.ablation as ablation

    seen = {}

    def fake_run(settings, physics, progress=None):
        seen["demo"] = settings.demo
        return []

    monkeypatch.setattr(ablation, "run_ablation", fake_run)
    monkeypatch.setattr(ablation, "table", lambda rows, settings: "table\n")
    assert main(["ablation", "--quiet", "--lateral-angle", "20", "--axial-angle", "30", "--sources", "refraction"]) == 0
    assert (seen["demo"].lateral_angle_deg, seen["demo"].axial_angle_deg) == (20.0, 30.0)


def test_demo_scan_protocol_takes_the_angles(monkeypatch):
    import USQA3DLib.demo as demo
    from USQA3DLib.demo import reconstruct_demo_scans

    captured = {}

    class Stop(Exception):
        pass

    def fake_box(phantom, simulator, inclusions, settings):
        captured["protocol"] = simulator.protocol
        raise Stop

    monkeypatch.setattr(demo, "reconstruction_box", fake_box)
    with pytest.raises(Stop):
        reconstruct_demo_scans(DemoSettings(inclusions=("sphere",), lateral_angle_deg=-20.0, axial_angle_deg=45.0))
    assert (captured["protocol"].lateral_angle_deg, captured["protocol"].axial_angle_deg) == (-20.0, 45.0)
    with pytest.raises(demo.SettingsError, match="lateral_angle_deg"):  # the protocol's bounds, at once
        DemoSettings(lateral_angle_deg=75.0)


@pytest.mark.slow
def test_full_ablation_of_every_tracker_over_three_seeds(tmp_path):
    """The recorded run of docs/reproduction.md (the sphere, every source, three seeds, each tracker)."""
    for tracker in ("robot", "optical", "em"):
        out = tmp_path / f"{tracker}.md"
        assert main(["ablation", "--tracker", tracker, "--inclusions", "sphere", "--quiet", "-o", str(out)]) == 0
        text = out.read_text()
        assert "| baseline |" in text and "3/3" in text


@pytest.mark.slow
@pytest.mark.parametrize("tracker", ["robot", "optical", "em"])
def test_demo_pipeline_finds_all_four_targets_with_every_tracker(tracker):
    """With the documented physics and the demo's settings (hole filling), every target is found."""
    from USQA3DLib.study.ablation import measure_scan

    result = measure_scan(DemoSettings(tracker=tracker))
    assert result.pop("_found") == (4, 4)
    assert all(target["dsc"] > 0.87 for target in result.values())  # the prism ~0.90, the others ~0.93-0.95


def test_ablation_table_names_the_scan_angles():
    row = AblationRow("baseline", False, {"dsc": [0.9, 0.92], "hd95_mm": [1.0, 1.2], "volume_error_pct": [1.0, 2.0]},
                      [(1, 1), (1, 1)])
    tilted = AblationSettings(demo=DemoSettings(inclusions=("sphere",), lateral_angle_deg=20.0))
    assert "axial 0 deg, lateral 20 deg" in table([row], tilted)
    assert "lateral" not in table([row], AblationSettings(demo=DemoSettings(inclusions=("sphere",))))
