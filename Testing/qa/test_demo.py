"""``usqa3d demo``: simulate, segment, reconstruct, QA and report, end to end."""

from __future__ import annotations

import json

import pytest

from USQA3DLib import cli


def test_demo_on_a_quick_sweep_of_the_sphere_writes_a_report_that_finds_it(tmp_path, capsys):
    """A reduced scan (the sphere only, 15 mm/s, 0.75 mm voxels) through the very same code as the full demo."""
    out = tmp_path / "demo"
    code = cli.main(["demo", "-o", str(out), "--inclusions", "sphere", "--speed", "15", "--spacing", "0.75",
                     "--no-progress"])
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    (sphere,) = report["targets"]
    assert sphere["found"] and sphere["agreement"]["dsc"] > 0.85
    assert abs(sphere["fit"]["radius_error_mm"]) < 1.0
    printed = capsys.readouterr().out
    assert f"Report: {out / 'report.html'}" in printed and "1/2" in printed and "2/2" in printed
    assert (out / "reconstruction.nrrd").is_file()


def test_demo_binarises_at_the_threshold_it_is_given(tmp_path):
    """The default counts every voxel a target pixel reached (LINEAR spreads the boundary over a voxel), so its
    sphere is larger than the one the midpoint threshold keeps, by about a voxel's shell."""
    volumes = {}
    for threshold in ("1", "128"):
        out = tmp_path / threshold
        assert cli.main(["demo", "-o", str(out), "--inclusions", "sphere", "--speed", "15", "--threshold", threshold,
                         "--no-progress"]) == 0
        (sphere,) = json.loads((out / "report.json").read_text())["targets"]
        volumes[threshold] = sphere["agreement"]["volume_error_pct"]
    assert volumes["1"] > volumes["128"] + 8.0  # a 0.5 mm shell on an 11.6 mm sphere is +13 % of volume


def test_demo_rejects_bad_reconstruction_options(tmp_path, capsys):
    assert cli.main(["demo", "-o", str(tmp_path), "--threshold", "300"]) == 2
    assert "--threshold" in capsys.readouterr().err
    for argv in (["--interpolation", "CUBIC"], ["--compounding", "SUM"]):  # argparse's own usage error
        with pytest.raises(SystemExit) as exited:
            cli.main(["demo", "-o", str(tmp_path)] + argv)
        assert exited.value.code == 2
        assert argv[0] in capsys.readouterr().err


def test_demo_with_all_trackers_grades_the_same_frames_three_ways(tmp_path, capsys):
    """``--tracker all``: one simulated sweep, reconstructed through the robot's, the optical and the EM
    chain, each graded in its own folder beside the paper's column, and a comparison page over the three."""
    import numpy as np

    from USQA3DLib.io.volume import read_volume

    out = tmp_path / "demo"
    code = cli.main(["demo", "-o", str(out), "--inclusions", "sphere", "--speed", "15", "--spacing", "0.75",
                     "--tracker", "all", "--no-progress"])
    assert code == 0
    printed = capsys.readouterr().out
    assert f"Report: {out / 'comparison.html'}" in printed
    volumes = {}
    for tracker in ("robot", "optical", "em"):
        report = json.loads((out / tracker / "report.json").read_text())
        (sphere,) = report["targets"]
        assert sphere["found"], (tracker, report["summary"])
        assert report["assessment"]["published"]["tracker"] == tracker
        volumes[tracker] = read_volume(out / tracker / "reconstruction.nrrd").array
        assert f"{tracker}: " in printed
    frames = {line.split(":")[0].strip(): line for line in printed.splitlines() if "frames reconstructed" in line}
    assert len({line.split(": ")[1] for line in frames.values()}) == 1  # the same frames for all three
    assert not np.array_equal(volumes["robot"], volumes["em"])  # through different chains
    assert (out / "comparison.csv").read_text().count("\n") > 3


def test_demo_rejects_an_unknown_inclusion(tmp_path, capsys):
    assert cli.main(["demo", "-o", str(tmp_path), "--inclusions", "cone"]) == 2
    assert "cone" in capsys.readouterr().err


@pytest.mark.slow
def test_full_baseline_demo_finds_all_four_targets(tmp_path):
    out = tmp_path / "demo"
    assert cli.main(["demo", "-o", str(out), "--no-progress"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert all(t["found"] for t in report["targets"])
    # every target near its resolution ceiling (r' = 0.5 mm): the prism, whose edges the voxel shell rounds,
    # furthest below (0.907 against 0.917)
    assert all(abs(t["agreement"]["dsc"] - t["dsc_ceiling"]) < 0.02 for t in report["targets"])


def test_the_robots_sphere_lands_on_the_papers_resolution_ceiling(tmp_path):
    """Issue 17's criterion: the baseline robot scan's sphere, with the documented physics and the demo's
    reconstruction, lands within 0.01 of the paper's resolution ceiling (0.937 at r' = 0.5 mm), not above it."""
    out = tmp_path / "demo"
    assert cli.main(["demo", "-o", str(out), "--inclusions", "sphere", "--no-progress"]) == 0
    (sphere,) = json.loads((out / "report.json").read_text())["targets"]
    ceiling = sphere["dsc_ceiling"]
    assert ceiling == pytest.approx(0.937, abs=0.001)
    assert ceiling - 0.01 <= sphere["agreement"]["dsc"] <= ceiling + 0.002
    assert sphere["fit"]["radius_error_mm"] == pytest.approx(0.48, abs=0.1)  # the paper's +0.48 mm


def test_frames_rendered_and_segmented_on_threads_equal_those_made_one_by_one():
    """The demo renders and segments on worker threads: the frames must not depend on that."""
    from concurrent.futures import ThreadPoolExecutor

    import numpy as np

    from USQA3DLib.segmentation import segment_frame
    from USQA3DLib.simulation.protocol import ScanProtocol
    from USQA3DLib.simulation.scan import ScanSimulator

    simulator = ScanSimulator(protocol=ScanProtocol(speed_mm_s=15.0, inclusions=("sphere",)), seed=3)
    indexes = range(len(simulator) // 2 - 4, len(simulator) // 2 + 4)

    def make(index):
        return segment_frame(simulator.frame(index).frame).image

    one_by_one = [make(i) for i in indexes]
    with ThreadPoolExecutor(max_workers=4) as pool:
        threaded = list(pool.map(make, indexes))
    assert any(mask.any() for mask in one_by_one)  # the sphere is in these frames
    for a, b in zip(one_by_one, threaded):
        np.testing.assert_array_equal(a, b)
