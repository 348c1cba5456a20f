"""What a test asks of the table's valves against what they deliver: the capacity is the
speed the simulated piston saturates at, the demand the velocity of the test's motion in a
time record, and a test beyond it is refused before anything moves."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from rths.errors import ConfigError
from rths.io.config import config_from_dict
from rths.lab.capacity import check_velocity, velocity_demand
from rths.lab.compensation_run import TestContext as Context
from rths.lab.compensation_run import run_compensation
from rths.lab.configured import lab_for_test
from rths.lab.preflight import PEAK_FACTOR
from rths.lab.virtual import virtual_lab_from_config
from rths.transfer.iteration import predicted_test_motion
from rths.units import GPM, INCH, PSI


def _lab(path, exciter_rms_in: float | None = None):
    d = tomllib.loads(path.read_text(encoding="utf-8"))
    if exciter_rms_in is not None:
        d["equipment"]["exciter"]["rms"] = f"{exciter_rms_in} in"
    cfg = config_from_dict(d, str(path))
    lab_cfg, system = lab_for_test(cfg, "test")
    backend = virtual_lab_from_config(lab_cfg, system, payload=True)
    return backend, system, lab_cfg.fixture.interface_height


def test_the_capacity_is_the_speed_the_simulated_piston_saturates_at(example_paths):
    lab, _, _ = _lab(example_paths["6dof"])
    cap = lab.velocity_capacity()
    # the [lab] defaults: 1 gpm rated at 1000 psi over both edges, 3000 psi supply, 1 in²
    # piston, 1 % underlap: Q = Q_r √(p_s / Δp_r) (1 + u) at no load
    analytic = 1.0 * GPM * np.sqrt(3000 * PSI / (1000 * PSI)) * 1.01 / INCH**2
    assert set(cap) == set(lab.geometry.names)
    assert all(v == pytest.approx(analytic, rel=1e-12) for v in cap.values())
    # a 15 mm heave step opens the vertical valves fully (k_p e = 2 ≫ 1): the pistons slew
    # at the valve's flow limit, less what friction takes
    n = 1024
    u = np.zeros((n, len(lab.inputs)))
    for name in ("Z1", "Z2", "Z3"):
        u[:, lab.input_index(name)] = 0.015
    with lab:
        block = lab.run_block(u)
    z = [lab.geometry.names.index(a) for a in ("Z1", "Z2", "Z3")]
    v = np.diff(block.truth["lvdt"][:, z], axis=0) * lab.fs
    assert block.events["valve_saturated"]["Z1"] > 0
    peak = np.abs(v).max(axis=0)
    assert np.all(peak <= cap["Z1"] * 1.001) and np.all(peak > 0.97 * cap["Z1"])


def test_the_demand_is_the_velocity_of_the_tests_motion(example_paths):
    lab, system, h = _lab(example_paths["6dof"])
    demand = velocity_demand(system, lab.geometry, h)
    # oracle: the same test as a time record (TPHS of one random stage drive, circular
    # FFT filtering), differentiated in time; two 400 s records
    rms = []
    for seed in range(2):
        _, x = predicted_test_motion(system, lab.geometry, h, 400 * 1024, 1024.0,
                                     np.random.default_rng(seed))  # fmt: skip
        rms.append(np.std(np.gradient(x, axis=0) * 1024.0, axis=0))
    measured = np.mean(rms, axis=0)
    moved = demand > 1e-3  # Y1 hardly moves with the exciter along x
    assert list(np.array(lab.geometry.names)[moved]) == ["X1", "X2", "Z1", "Z2", "Z3"]
    np.testing.assert_allclose(demand[moved], measured[moved], rtol=0.06)


def test_a_test_the_valves_cannot_follow_is_refused_before_anything_moves(example_paths):
    lab, system, h = _lab(example_paths["6dof"])
    nominal = check_velocity(lab, system, lab.geometry, h)
    assert nominal.fits and 0.7 < nominal.usage.max() < 0.9  # the example: 3σ at 83 %
    hot_lab, hot, _ = _lab(example_paths["6dof"], exciter_rms_in=0.3)
    check = check_velocity(hot_lab, hot, hot_lab.geometry, h)
    # velocity is linear in the drive
    np.testing.assert_allclose(check.demand_rms, nominal.demand_rms * 1.5, rtol=1e-9)
    assert not check.fits
    with hot_lab, pytest.raises(ConfigError) as info:
        run_compensation(hot_lab, context=Context(hot, hot_lab.geometry, h))
    assert hot_lab.time == 0.0  # refused before the first identification
    err = info.value
    assert err.where == "equipment.exciter.rms"
    worst = hot_lab.geometry.names[int(np.argmax(check.usage))]
    assert f"asks {worst} for {check.demand_rms.max():.3f} m/s" in err.message
    # the largest drive the hint names puts the worst actuator's 3σ exactly at capacity
    largest = check.largest_exciter_rms
    assert f"at most {largest / INCH:.3g} in" in err.hint
    at_limit = check.demand_rms * largest / hot.exciter.rms
    assert np.max(PEAK_FACTOR * at_limit / check.capacity) == pytest.approx(1.0, rel=1e-12)


def test_the_operator_can_override_the_refusal_and_the_record_says_so(example_paths):
    from rths.io.config import CompensationConfig

    hot_lab, hot, h = _lab(example_paths["6dof"], exciter_rms_in=0.3)
    short = CompensationConfig(iterations=1, duration_s=6.0)
    with hot_lab:
        run = run_compensation(hot_lab, context=Context(hot, hot_lab.geometry, h),
                               settings=short, nperseg=1024, allow_saturation=True)  # fmt: skip
    recorded = run.compensator.info["velocity_capacity"]
    check = check_velocity(hot_lab, hot, hot_lab.geometry, h)
    assert recorded["overridden"] is True and recorded["fits"] is False
    assert recorded["demand_rms_m_s"] == pytest.approx(
        dict(zip(check.actuators, check.demand_rms, strict=True)), rel=1e-12
    )
    # the override drove the saturating test (refused above with the table at rest)
    assert hot_lab.time >= 6.0
