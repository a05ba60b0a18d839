"""The closed loop with sensing: plant -> sensors -> estimator -> controller, with the
reference, under the kit's master; the presets, the multi-rate runs, the command line, sweeps
and the five-FMU SSP. The tracking requirements of the issue are asserted on the native FMUs
(the same C as every kind; their bit-for-bit agreement is tested with each FMU)."""
from __future__ import annotations

import math
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from uavarm.cosim.master import Master
from uavarm.cosim.metrics import ee_metrics, estimate_attitude_error, estimate_metrics
from uavarm.cosim.scenarios import SENSING_FILES, ScenarioError, scenario_run
from uavarm.cosim.sensing import PRESETS


@pytest.fixture(scope="module")
def native(dist):
    folder = dist / "native"
    if not all((folder / f).is_file() for f in ("UAVARMPlant.fmu", *SENSING_FILES.values())):
        pytest.skip("no native FMUs in this build (uavarm build warned why)")
    return folder


def run(folder, scenario, sensors="lab", t_end=None, rates=None, overrides=(), record=None):
    sr = scenario_run(scenario, folder, sensors=sensors, t_end=t_end, rates=rates, overrides=list(overrides))
    if record is not None:
        sr.config.record = record
    res = Master(sr.config).run()
    return sr, res


def ee_error(data):
    return np.linalg.norm(np.column_stack([data[f"plant.ee.p.{k}"] - data[f"reference.ref.p.{k}"] for k in "xyz"]),
                          axis=1)


def test_every_input_is_fed_and_the_controller_reads_the_estimate(native):
    sr = scenario_run("circle", native, sensors="lab", t_end=0.01)
    cfg = sr.config
    fed = {dst for _, dst in cfg.connections}
    from fmpy import read_model_description

    for f in cfg.fmus:
        inputs = {v.name for v in read_model_description(str(f.path)).modelVariables if v.causality == "input"}
        assert {f"{f.name}.{i}" for i in inputs} <= fed, f.name
    sources = {dst: src for src, dst in cfg.connections}
    assert sources["controller.p.x"] == "estimator.p.x"
    assert sources["controller.ref.p.x"] == "reference.ref.p.x"
    assert sources["sensors.specific_force.z"] == "plant.specific_force.z"
    assert sources["estimator.imu.gyro.x"] == "sensors.imu.gyro.x"
    # the estimator starts where the plant starts (its init.* are the plant's placement)
    plant, est = (next(f for f in cfg.fmus if f.name == n) for n in ("plant", "estimator"))
    assert est.parameters["init.p.z"] == plant.parameters["init.p.z"]


def test_lab_circle_meets_the_requirement(native):
    sr, res = run(native, "circle")
    assert res.ok, res.error
    m = ee_metrics(res.data, sr.window)
    assert m["pos_rmse"] <= 2e-3, f"circle, lab: EE RMSE {m['pos_rmse'] * 1e3:.3f} mm (must be <= 2 mm)"
    # the estimate is what the controller flew on: it is close to the truth, and not the truth
    t = res.data["time"]
    w = (t >= sr.window[0]) & (t <= sr.window[1])
    est = np.linalg.norm(np.column_stack([res.data[f"estimator.p.{k}"] - res.data[f"plant.p.{k}"] for k in "xyz"]),
                         axis=1)[w]
    assert 0.0 < est.max() < 2e-3
    # and the filter is consistent in the loop: the mean NEES of its nine position, velocity and
    # attitude error states is near 9 (8.6 measured; samples 10 ms apart are far from independent,
    # hence the wide band), each state's term near 1
    e = estimate_metrics(res.data, sr.window)
    assert 6.0 < e["nees"] < 13.5, e
    assert all(0.5 < e[f"nees.{s}.{k}"] < 2.0 for s in ("p", "v", "att") for k in "xyz"), e


def test_a_filter_that_trusts_the_motion_capture_more_tracks_better(native):
    """docs/sensing.md, "Tuning the filter for the loop": the estimator told ten times the
    accelerometer noise the sensors make takes a third off the EE error on circle (0.95 to 0.63
    mm), with a larger estimation error and an under-confident filter."""
    runs = {}
    for factor in (1.0, 10.0):
        sr, res = run(native, "circle", overrides=[f"estimator.imu.acc.noise_density={factor * 2e-3}"])
        assert res.ok, res.error
        runs[factor] = ee_metrics(res.data, sr.window), estimate_metrics(res.data, sr.window)
    (ee1, est1), (ee10, est10) = runs[1.0], runs[10.0]
    assert ee10["pos_rmse"] < 0.75 * ee1["pos_rmse"]
    assert est10["p_rmse"] > 1.3 * est1["p_rmse"] and est10["v_rmse"] > 2.0 * est1["v_rmse"]
    assert est10["nees"] < 0.8 * est1["nees"]


def test_the_attitude_error_is_the_body_frame_rotation_vector():
    """q_true = q_est (x) Exp(delta), with scipy's rotations as the oracle."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(4)
    est = Rotation.random(50, random_state=5)
    axis = rng.normal(size=(50, 3))
    angle = np.array([0.0, 1e-9, 1e-4, 0.3, 2.0, 3.1, np.pi - 1e-6]).repeat(8)[:50]  # a rotation vector: < pi
    delta = axis / np.linalg.norm(axis, axis=1, keepdims=True) * angle[:, None]
    true = est * Rotation.from_rotvec(delta)
    cols = {}
    for name, r in (("estimator", est), ("plant", true)):
        xyzw = r.as_quat() * rng.choice([-1.0, 1.0], size=(50, 1))  # either sign of a quaternion
        cols.update({f"{name}.quat.{k}": xyzw[:, i] for k, i in zip("wxyz", (3, 0, 1, 2))})
    np.testing.assert_allclose(estimate_attitude_error(cols), delta, rtol=0, atol=1e-12)


def test_lab_tower_hold_meets_the_requirement(native):
    sr, res = run(native, "tower", t_end=19.0)
    assert res.ok, res.error
    m = ee_metrics(res.data, sr.window)
    assert m["pos_max"] <= 0.02, f"tower hold, lab: EE max {m['pos_max'] * 1e3:.2f} mm (must be <= 20 mm)"


@pytest.mark.parametrize("rate", [500.0, 250.0])
@pytest.mark.parametrize("sensors", ["ideal", "lab"])
def test_a_slower_controller_stays_bounded(native, sensors, rate):
    sr, res = run(native, "circle", sensors=sensors, t_end=8.0, rates={"controller": rate})
    assert res.ok, res.error
    err = ee_error(res.data)
    assert np.all(np.isfinite(err)) and err[res.data["time"] >= 5.0].max() < 0.02


def test_the_degraded_preset_stays_bounded(native):
    sr, res = run(native, "circle", sensors="degraded", t_end=8.0)
    assert res.ok, res.error
    assert ee_error(res.data)[res.data["time"] >= 5.0].max() < 0.05


@pytest.mark.long
@pytest.mark.parametrize("scenario", ["circle", "wrist", "tower"])
@pytest.mark.parametrize("sensors", [p for p in PRESETS if p != "ideal"])
def test_every_preset_and_scenario_is_bounded(native, sensors, scenario):
    sr, res = run(native, scenario, sensors=sensors)
    assert res.ok, res.error
    err = ee_error(res.data)
    assert np.all(np.isfinite(err)) and err.max() < 0.5


def test_seeds_reach_the_sensors_and_a_seed_repeats_its_run(native):
    record = ["plant.ee.p.x", "estimator.p.x", "sensors.imu.gyro.x"]
    runs = [run(native, "hover", t_end=0.3, overrides=[f"sensors.seed={s}"], record=record)[1] for s in (3, 3, 4)]
    assert all(r.ok for r in runs)
    for c in record:
        np.testing.assert_array_equal(runs[0][c], runs[1][c], err_msg=c)
    assert not np.array_equal(runs[0]["sensors.imu.gyro.x"], runs[2]["sensors.imu.gyro.x"])
    assert not np.array_equal(runs[0]["plant.ee.p.x"], runs[2]["plant.ee.p.x"])


def test_sensing_instances_are_refused_without_sensing(native):
    with pytest.raises(ScenarioError, match="runs only with sensing"):
        scenario_run("hover", native, overrides=["sensors.seed=3"])
    with pytest.raises(ScenarioError, match="unknown sensing preset 'fog'"):
        scenario_run("hover", native, sensors="fog")
    with pytest.raises(ScenarioError, match="has no parameter 'imu.nope'"):
        scenario_run("hover", native, sensors="lab", overrides=["sensors.imu.nope=1"])


def test_the_command_line_runs_a_preset_at_a_rate(native, tmp_path):
    out = tmp_path / "results"
    proc = subprocess.run([sys.executable, "-m", "uavarm.cosim", "--dist", str(native.parent), "run", "hover",
                           "--fmus", "native", "--sensors", "lab", "--rate", "controller=500", "--t-end", "0.2",
                           "--set", "sensors.seed=7", "--no-plots", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    folders = list(out.iterdir())
    assert [f.name for f in folders] == ["hover_coordinated__sensors=lab__rate.controller=500__sensors.seed=7"]
    header = (folders[0] / "results.csv").read_text().splitlines()[0].split(",")
    assert "estimator.cov.p.x" in header and "sensors.mocap.p.x" in header
    bad = subprocess.run([sys.executable, "-m", "uavarm.cosim", "--dist", str(native.parent), "run", "hover",
                          "--fmus", "native", "--rate", "controller=300", "--t-end", "0.2", "--no-plots",
                          "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "not an integer multiple of the master's step" in bad.stderr


def test_a_run_with_sensing_reports_the_estimate_beside_the_ee_errors(native, tmp_path):
    """``uavarm run --sensors lab`` prints the estimator's errors and NEES over the window (what
    a user tuning the filter reads, docs/sensing.md, "Tuning the filter for the loop"); a run
    without sensing has no such line."""
    from uavarm.cosim.cli import summary
    from uavarm.cosim.runs import run_scenario

    for sensors in ("lab", "ideal"):
        result, metrics, folder = run_scenario("wrist", t_end=2.0, sensors=sensors, dist=native, plots=False,
                                               quiet=True, out=tmp_path)
        assert result.ok, result.error
        text = summary("wrist", "coordinated", result, metrics, folder)
        if sensors == "ideal":
            assert "estimate" not in metrics and "estimate of the body" not in text
            continue
        e = metrics["estimate"]
        assert e == estimate_metrics(result.data, (1.0, 2.0))
        assert 0.0 < e["p_rmse"] < 1e-3 and 0.0 < e["att_rmse"] < 2e-3 and 3.0 < e["nees"] < 27.0
        line = next(ln for ln in text.splitlines() if "estimate of the body over 1-2 s" in ln)
        assert f"RMSE {e['p_rmse'] * 1e3:.3f} mm" in line and f"mean NEES {e['nees']:.2f}" in line


def test_sweeps_take_the_sensing_parameters(native):
    from uavarm.cosim.sweep import Study, SweepError

    Study("circle", vary={"sensors.seed": "choice:1,2,3", "estimator.mocap.sigma_p": "uniform:1e-4:1e-3"},
          sensors="lab").validate()
    with pytest.raises(SweepError, match="add --sensors lab"):
        Study("circle", vary={"sensors.seed": "choice:1,2"}).validate()
    with pytest.raises(SweepError, match="the core engine has no sensing"):
        Study("circle", vary={"plant.payload.m": "uniform:0:0.1"}, sensors="lab", engine="core").validate()


def test_the_five_fmu_ssp_validates_and_runs_in_fmpy(native, tmp_path):
    pytest.importorskip("lxml")
    from uavarm.cosim.ssp import run_ssp, validate_ssp, write_ssp

    ssp = write_ssp(native, tmp_path / "UAVARM_sensing.ssp", "hover", sensors="lab")
    assert validate_ssp(ssp) == []
    with zipfile.ZipFile(ssp) as zf:
        names = set(zf.namelist())
    assert {f"resources/{f}" for f in SENSING_FILES.values()} <= names
    res = run_ssp(ssp, stop_time=0.2)
    z = res["plant.p.z"]
    assert np.all(np.isfinite(z)) and abs(z[-1] - z[0]) < 0.05  # hovering on the estimate
    assert math.isfinite(res["estimator.cov.p.x"][-1])
