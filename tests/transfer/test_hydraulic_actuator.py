"""Servo-hydraulic actuator: validation, oil-column frequency, energy balance."""

from __future__ import annotations

import numpy as np
import pytest

from rths.errors import ModelError
from rths.lab.rig import Rig
from rths.models.structural import RigidBody
from rths.transfer.hydraulic import (
    HydraulicActuator,
    PIDGains,
    ServoHydraulicActuator,
    ServoValve,
)
from rths.transfer.kinematics import uniaxial_geometry


@pytest.mark.parametrize(
    ("actuator", "field"),
    [
        (ServoHydraulicActuator(cylinder=HydraulicActuator(bulk_modulus=-1e9)), "bulk_modulus"),
        (ServoHydraulicActuator(cylinder=HydraulicActuator(piston_area=0.0)), "piston_area"),
        (ServoHydraulicActuator(valve=ServoValve(rated_flow=0.0)), "rated_flow"),
        (ServoHydraulicActuator(pid=PIDGains(kp=-1.0)), "pid.kp"),
        (ServoHydraulicActuator(stroke=-0.01), "stroke"),
        (ServoHydraulicActuator(cylinder=HydraulicActuator(chamber_volume=1e-6)), "chamber"),
    ],
)
def test_non_physical_parameters_name_the_field(actuator, field):
    with pytest.raises(ModelError) as err:
        actuator.validate("lab.actuators.X1")
    assert field in err.value.where
    assert err.value.where.startswith("lab.actuators.X1")


def _uniaxial(actuator, mass=100.0):
    body = RigidBody(mass, np.eye(3), [0, 0, 0], "platen")
    return Rig.hydraulic_table(uniaxial_geometry(), [actuator], body)


def test_oil_column_frequency_matches_2_beta_a2_over_v():
    # nearly closed valve (tiny loop gain, no underlap/leakage/friction): the linearised
    # platen-on-oil-column mode must be sqrt(2 β A² / (V0 m)) exactly
    cyl = HydraulicActuator(leakage=0.0, coulomb_friction=0.0, viscous_friction=0.0)
    act = ServoHydraulicActuator(
        valve=ServoValve(underlap=0.0), cylinder=cyl, pid=PIDGains(kp=1e-6)
    )
    rig = _uniaxial(act, mass=100.0)
    x0 = rig.x.copy()
    idx = [0, 6] + [24 + k for k in range(7)]
    A = np.zeros((len(idx), len(idx)))
    for j, col in enumerate(idx):
        h = max(1e-8, 1e-7 * abs(x0[col]))
        xp, xm = x0.copy(), x0.copy()
        xp[col] += h
        xm[col] -= h
        A[:, j] = (rig.derivative(xp, [0.0])[idx] - rig.derivative(xm, [0.0])[idx]) / (2 * h)
    lam = np.linalg.eigvals(A)
    f_osc = np.abs(lam.imag[lam.imag > 1]) / (2 * np.pi)
    expected = np.sqrt(act.hydraulic_stiffness / 100.0) / (2 * np.pi)
    assert np.min(np.abs(f_osc - expected)) / expected < 1e-3


def test_step_response_settles_on_command_with_loop_time_constant():
    act = ServoHydraulicActuator()
    rig = _uniaxial(act, mass=120.0)
    fs, n = 1024.0, 4096
    cmd = np.full((n, 1), 0.002)
    out = rig.run(cmd, np.zeros(n), 1 / fs, 2)
    x = out.lvdt[:, 0]
    assert abs(x[-1] - 0.002) < 2e-5  # proportional loop, no load: settles on the command
    # first-order-like rise: 63 % at roughly 1/(2π f_loop), within the spool/oil-column lag
    t63 = np.argmax(x > 0.63 * 0.002) / fs
    tau = 1 / (2 * np.pi * act.loop_bandwidth_hz)
    assert tau < t63 < tau + 0.03


def test_energy_balance_closes_within_one_percent(system_6dof):
    from rths.lab.virtual import virtual_lab_from_config
    from rths.signals.excitation import band_limited_noise

    lab = virtual_lab_from_config({}, system_6dof).open()
    fs = lab.fs
    n = round(8 * fs)
    rng = np.random.default_rng(5)
    inputs = np.zeros((n, len(lab.inputs)))
    inputs[:, :6] = band_limited_noise(n, fs, 30.0, 0.05 * 0.0254, rng, 6)
    inputs[:, 6] = band_limited_noise(n, fs, 20.0, 0.005, rng, 1)[:, 0]
    e0 = lab.rig.stored_energy()
    lab.run_block(inputs, energy=True)
    rep = lab.energy_report()
    stored = sum(rep[k] - e0[k] for k in ("kinetic", "elastic", "fluid"))
    dissipated = sum(
        rep[k]
        for k in (
            "orifice",
            "leakage",
            "friction",
            "isolator_damping",
            "ground_damping",
            "base_damping",
        )
    )
    supplied = rep["pump"] + rep["exciter"]
    assert rep["pump"] > 0 and rep["orifice"] > 0 and rep["friction"] > 0
    residual = supplied - stored - dissipated
    assert abs(residual) < 0.01 * rep["pump"]
    # the mechanical side alone: piston work + exciter work = Δ(kinetic + elastic) + losses
    mech_losses = rep["friction"] + rep["isolator_damping"] + rep["base_damping"]
    mech_stored = rep["kinetic"] - e0["kinetic"] + rep["elastic"] - e0["elastic"]
    mech_in = rep["piston"] + rep["exciter"]
    assert abs(mech_in - mech_stored - mech_losses) < 1e-3 * abs(mech_in)
