"""Error sources of the chain: each switchable and scalable by name, each doing what it says."""

from __future__ import annotations

import math

import numpy as np
import pytest

from USQA3DLib.cli import main
from USQA3DLib.errors import UsageError
from USQA3DLib.simulation.chain import SCANNER_SPEED_M_S, ChainErrors, MediumSettings, water_speed_m_s
from USQA3DLib.simulation.protocol import ScanProtocol
from USQA3DLib.simulation.sources import SOURCES, Physics, physics_from_options

SHORT = ScanProtocol(inclusions=("sphere",))


def test_every_source_scales_and_switches_off_its_parameters():
    physics = Physics().with_values({"ChainErrors.holder_mm": 0.4, "ChainErrors.holder_deg": 0.2,
                                     "ChainErrors.pixel_scale": 0.01, "EMTrackerModel.distortion_deg": 0.1,
                                     "EMTrackerModel.orientation_precision_deg": 0.1})
    for source, (names, _) in SOURCES.items():
        doubled, off = physics.scaled(source, 2.0), physics.without(source)
        for name in names:
            assert physics.value(name) > 0, name  # every source is on in this physics
            assert doubled.value(name) == pytest.approx(2 * physics.value(name))
            assert off.value(name) == 0
        untouched = [n for other, (ns, _) in SOURCES.items() if other != source for n in ns if n not in names]
        assert all(off.value(n) == physics.value(n) for n in untouched)
    with pytest.raises(UsageError, match="unknown error source"):
        Physics().scaled("gremlins", 0)
    with pytest.raises(UsageError, match="no field"):
        Physics().with_values({"ChainErrors.nothing": 1})
    with pytest.raises(UsageError, match="calibration_mm"):
        Physics().with_values({"ChainErrors.calibration_mm": -1.0})
    assert physics_from_options(["calibration"], ["temporal=3"], ["ChainErrors.holder_mm=0.5"]).errors == \
        ChainErrors(calibration_mm=0.0, temporal_residual_s=0.003, holder_mm=0.5)


def _corners(image_to_probe):
    return np.array([[0, 0, 0, 1], [383, 0, 0, 1], [0, 799, 0, 1], [383, 799, 0, 1], [192, 400, 0, 1]], float) @ \
        np.asarray(image_to_probe).T


def test_calibration_error_has_the_stated_rms_over_the_field_of_view_and_is_off_at_zero():
    from USQA3DLib.simulation.probe import ProbeSpec

    probe = ProbeSpec()
    true = probe.image_to_probe()
    grid = np.stack(np.meshgrid(np.arange(0, 384, 16), np.arange(0, 800, 25)), -1).reshape(-1, 2)
    pixels = np.column_stack([grid, np.zeros(len(grid)), np.ones(len(grid))])
    errors = []
    for seed in range(400):
        setup = ChainErrors().draw(seed, probe.fov_width_mm, probe.depth_mm)
        shift = pixels @ (setup.calibration @ true - true).T
        errors.append(np.mean(np.sum(shift[:, :3] ** 2, axis=1)))
    assert math.sqrt(np.mean(errors)) == pytest.approx(ChainErrors().calibration_mm, rel=0.1)
    scan = Physics().simulator(protocol=SHORT, seed=3)
    np.testing.assert_allclose(scan.static_transforms("robot")["ImageToTransducer"],
                               scan.setup.calibration @ scan.image_to_probe())
    off = Physics().without("calibration").simulator(protocol=SHORT, seed=3)
    np.testing.assert_allclose(off.static_transforms("robot")["ImageToTransducer"], off.image_to_probe())
    # switching one source off leaves the others' draws as they were
    np.testing.assert_array_equal(off.setup.holders["robot"], scan.setup.holders["robot"])
    assert off.time_residuals == scan.time_residuals


def test_holder_and_pixel_scale_errors_change_what_is_written():
    errors = ChainErrors(calibration_mm=0.0, holder_mm=0.5, holder_deg=0.3, pixel_scale=0.01)
    draws = [errors.draw(seed, 38.4, 80.0) for seed in range(400)]
    shifts = [np.sum(d.holders[t][:3, 3] ** 2) for d in draws for t in d.holders]
    assert math.sqrt(np.mean(shifts)) == pytest.approx(0.5, rel=0.1)
    assert np.std([d.pixel_scale for d in draws]) == pytest.approx(0.01, rel=0.1)
    physics = Physics().with_values({"ChainErrors.holder_mm": 0.5, "ChainErrors.pixel_scale": 0.01})
    scan = physics.simulator(protocol=SHORT, trackers=("robot", "optical"), seed=2)
    written = scan.static_transforms("robot")
    true = np.asarray(scan.models["robot"].transducer_to_flange)
    np.testing.assert_allclose(written["TransducerToFlange"], true @ scan.setup.holders["robot"])
    np.testing.assert_allclose(np.diag(scan.calibrated_image_to_probe())[:2] / np.diag(scan.image_to_probe())[:2],
                               scan.setup.pixel_scale, rtol=0.02)
    optical = scan.static_transforms("optical")["MarkerToTransducer"]
    np.testing.assert_allclose(optical, scan.setup.holders["optical"] @
                               scan.models["optical"].static_transforms()["MarkerToTransducer"])


def test_speed_of_sound_moves_echoes_to_their_time_of_flight_depth():
    """A point 10 mm of water + 35 mm of agar deep shows at 10 * 1540 / c_water + 35 * 1540 / c_agar."""
    from USQA3DLib.phantom import load_phantom
    from USQA3DLib.simulation.bmode import BModeSettings, BModeSimulator
    from USQA3DLib.simulation.protocol import BASE_ROTATION

    phantom = load_phantom()
    medium = MediumSettings()
    pose = np.eye(4)
    pose[:3, :3] = BASE_ROTATION
    top = phantom.block_size_mm[2]
    pose[:3, 3] = (20.0, 40.0, top + 10.0)  # beside the inclusions, 10 mm of water
    point = np.array([[20.0, 40.0, top - 35.0]])
    peaks = {}
    for scale in (0.0, 1.0):
        factors = ChainErrors(speed_of_sound=scale).depth_factors(medium)
        bmode = BModeSimulator(phantom, settings=BModeSettings(speckle=False), medium=medium, depth_factors=factors)
        envelope = bmode.envelope(pose, None, (), (point, np.array([100.0])))
        column = envelope[:, np.argmin(np.abs(bmode.x))].astype(np.float64)
        window = slice(int(np.argmax(column)) - 5, int(np.argmax(column)) + 6)
        peaks[scale] = float(np.sum(bmode.y[window] * column[window] ** 2) / np.sum(column[window] ** 2))
    assert peaks[0.0] == pytest.approx(45.0, abs=0.03)
    expected = 10.0 * 1540.0 / water_speed_m_s(21.0) + 35.0 * 1540.0 / medium.agar_speed_m_s
    assert peaks[1.0] == pytest.approx(expected, abs=0.03)
    assert peaks[1.0] - peaks[0.0] > 0.15  # the water stretches more than the agar shrinks



def _refraction_peak(tilt_deg: float, refraction: float, water_mm: float = 10.0, agar_mm: float = 35.0):
    """Image a bright point ``agar_mm`` under the surface with a probe tilted ``tilt_deg`` about its lateral
    axis over ``water_mm`` of water, the point placed where Snell's law (written with angles, not the
    simulator's vector form) says the central beam reaches that depth. Returns the probe offset (mm, along
    the beam's horizontal heading) where the echo is strongest and the echo's displayed depth there."""
    from scipy.spatial.transform import Rotation

    from USQA3DLib.phantom import load_phantom
    from USQA3DLib.simulation.bmode import BModeSettings, BModeSimulator
    from USQA3DLib.simulation.protocol import BASE_ROTATION

    phantom = load_phantom()
    medium = MediumSettings()
    errors = ChainErrors(refraction=refraction)
    bmode = BModeSimulator(phantom, settings=BModeSettings(speckle=False), medium=medium,
                           depth_factors=errors.depth_factors(medium),
                           refraction_ratio=errors.refraction_ratio(medium))
    rotation = BASE_ROTATION @ Rotation.from_euler("x", tilt_deg, degrees=True).as_matrix()
    beam = rotation[:, 1]
    heading = np.array([beam[0], beam[1], 0.0]) / math.hypot(beam[0], beam[1])
    t_water = math.acos(-beam[2])
    t_agar = math.asin(medium.agar_speed_m_s / medium.water_speed * math.sin(t_water))
    top = phantom.block_size_mm[2]
    face = np.array([20.0, 40.0, top + water_mm])
    point = face + heading * (water_mm * math.tan(t_water) + agar_mm * math.tan(t_agar))
    point[2] = top - agar_mm
    offsets = np.linspace(-1.5, 2.5, 41)
    peaks, depths = [], []
    for offset in offsets:
        pose = np.eye(4)
        pose[:3, :3] = rotation
        pose[:3, 3] = face + offset * heading
        envelope = bmode.envelope(pose, None, (), (point[None, :], np.array([100.0])))
        column = envelope[:, np.argmin(np.abs(bmode.x))].astype(np.float64)
        j = int(np.argmax(column))
        window = slice(j - 8, j + 9)
        energy = float(np.sum(column[window] ** 2))  # the echo's energy: whatever row its peak falls on
        peaks.append(energy)
        depths.append(float(np.sum(bmode.y[window] * column[window] ** 2) / energy) if energy > 0 else np.nan)
    best = int(np.argmax(peaks))
    near = slice(best - 4, best + 5)
    a, b, _ = np.polyfit(offsets[near], np.log(np.asarray(peaks)[near]), 2)  # a Gaussian beam: log is quadratic
    vertex = -b / (2 * a)
    shown = (water_mm / math.cos(t_water) * SCANNER_SPEED_M_S / medium.water_speed
             + agar_mm / math.cos(t_agar) * SCANNER_SPEED_M_S / medium.agar_speed_m_s)
    depth = float(np.interp(vertex, offsets[near], np.asarray(depths)[near]))  # the depth moves with the probe
    return vertex, depth, shown, agar_mm * (math.tan(t_agar) - math.tan(t_water))


def test_refraction_puts_the_beam_where_snells_law_bends_it_under_a_tilt():
    """A 20 deg tilt over water into the faster agar bends the beam 0.87 deg away from the normal: the echo of a
    point 35 mm under the surface is strongest where the bent beam meets it, 0.6 mm past the straight line,
    and shows at its time-of-flight depth along the bent path."""
    bent, depth, shown, lead = _refraction_peak(20.0, 1.0)
    assert lead == pytest.approx(0.61, abs=0.02)
    assert bent == pytest.approx(0.0, abs=0.01)
    assert depth == pytest.approx(shown, abs=0.01)
    straight, _, _, _ = _refraction_peak(20.0, 0.0)  # refraction off: the straight beam must travel further
    assert straight == pytest.approx(lead, abs=0.01)
    _, _, _, lead_other = _refraction_peak(-20.0, 1.0)
    assert lead_other == pytest.approx(lead)  # the bend follows the tilt's side


def test_refraction_leaves_an_untilted_probe_alone():
    """At normal incidence Snell's law bends nothing: the image with refraction on equals the one without."""
    from USQA3DLib.phantom import load_phantom
    from USQA3DLib.simulation.bmode import BModeSimulator
    from USQA3DLib.simulation.protocol import BASE_ROTATION

    phantom = load_phantom()
    medium = MediumSettings()
    pose = np.eye(4)
    pose[:3, :3] = BASE_ROTATION
    pose[:3, 3] = (60.0, 40.0, phantom.block_size_mm[2] + 10.0)
    images = []
    for refraction in (0.0, 1.0):
        errors = ChainErrors(refraction=refraction)
        bmode = BModeSimulator(phantom, medium=medium, depth_factors=errors.depth_factors(medium),
                               refraction_ratio=errors.refraction_ratio(medium))
        images.append(bmode.envelope(pose))
    assert ChainErrors().refraction_ratio(medium) == pytest.approx(1.0417, abs=1e-4)
    np.testing.assert_allclose(images[1], images[0], rtol=1e-4, atol=1e-6)


def test_temporal_residual_shifts_the_pose_along_the_sweep_by_speed_times_residual():
    base = Physics().without("robot-precision", "robot-kinematics", "calibration")
    for physics, expect_zero in ((base.without("temporal"), True), (base.scaled("temporal", 20.0), False)):
        scan = physics.simulator(protocol=SHORT, seed=4)
        residual = scan.time_residuals["robot"]
        tool = np.asarray(scan.models["robot"].transducer_to_flange)
        shifts = []
        for index in range(30, 60):
            tracked = scan.phantom_to_world @ np.eye(4)
            tracked = np.linalg.inv(scan.phantom_to_world) @ scan.tracked["robot"][0][index] @ tool
            true = scan.plan.pose_at(float(scan.true_times[index]))
            shifts.append(tracked[0, 3] - true[0, 3])  # the baseline sweep runs along Phantom x
        if expect_zero:
            assert np.max(np.abs(shifts)) < 0.02  # image and tracker jitter only
        else:
            assert abs(residual) > 0.001
            assert np.mean(shifts) == pytest.approx(SHORT.speed_mm_s * residual, abs=0.01)


def test_simulate_command_takes_sources_and_parameters(tmp_path, capsys):
    out = tmp_path / "S.igs.nrrd"
    code = main(["simulate", "--inclusions", "sphere", "--max-frames", "3", "--no-progress", "-o", str(out),
                 "--off", "calibration", "--error", "robot-kinematics=2", "--set", "ChainErrors.holder_mm=0.5",
                 "--no-truth"])
    assert code == 0
    for argv, message in ((["--off", "gremlins"], "gremlins"), (["--error", "calibration"], "SOURCE=FACTOR"),
                          (["--set", "ChainErrors.calibration_mm=-2"], "calibration_mm"),
                          (["--set", "Nothing.x=1"], "unknown parameter")):
        assert main(["simulate", "-o", str(out), "--no-progress"] + argv) == 2
        assert message in capsys.readouterr().err
