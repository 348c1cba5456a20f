"""Calibration targets of the virtual 6-DOF table (the source's [4.5] and [4.7])."""

from __future__ import annotations

import numpy as np
import pytest

from rths.lab.identification import frf_metrics, identify_transfer_system
from rths.lab.virtual import virtual_lab_from_config

IN = 0.0254
NAMES = ("X1", "X2", "Y1", "Z1", "Z2", "Z3")


@pytest.fixture(scope="module")
def ident_small(system_6dof):
    lab = virtual_lab_from_config({}, system_6dof).open()
    return identify_transfer_system(lab, rms=0.02 * IN, rng=np.random.default_rng(1))


def test_uncompensated_table_with_payload_matches_the_source(ident_small):
    for name in NAMES:
        m = ident_small.metrics[name]
        assert 20.0 <= m["mag_drop_db"] <= 25.0, (name, m)
        assert 25.0 <= m["delay_ms"] <= 30.0, (name, m)
    assert ident_small.max_offdiag_coherence < 0.1
    assert np.all(np.diag(ident_small.coherence_matrix) > 0.95)


def test_identified_frf_matches_linearised_model(system_6dof):
    # small amplitude, no Coulomb friction and no valve underlap (both are amplitude
    # nonlinearities that a linearisation at rest misrepresents): the identified FRF must
    # agree with the model linearised at rest, with the one-sample I/O delay and the
    # zero-order hold added (1.5 samples)
    cfg = {"hydraulics": {"coulomb_friction": 0.0, "underlap": 0.0}}
    lab = virtual_lab_from_config(cfg, system_6dof).open()
    ident = identify_transfer_system(lab, rms=0.02 * IN, rng=np.random.default_rng(1))
    f = ident.frf.freq
    sel = (f >= 1) & (f <= 20)
    hold = np.exp(-2j * np.pi * f[sel] * 1.5 / lab.fs)[:, None, None]
    H = lab.linearize().frequency_response(f[sel]) * hold
    for i in range(6):
        meas = ident.frf.H[sel, i, i]
        err_db = 20 * np.log10(np.abs(meas) / np.abs(H[:, i, i]))
        err_deg = np.degrees(np.angle(meas / H[:, i, i]))
        assert np.median(np.abs(err_db)) < 0.3, NAMES[i]
        assert np.percentile(np.abs(err_db), 90) < 1.0, NAMES[i]
        assert np.median(np.abs(err_deg)) < 1.0, NAMES[i]
        # (single bins at the lightly damped equipment modes are resolution-limited)
        assert np.percentile(np.abs(err_deg), 90) < 5.0, NAMES[i]


def test_amplitude_dependence(system_6dof, ident_small):
    lab = virtual_lab_from_config({}, system_6dof).open()
    big = identify_transfer_system(lab, rms=0.20 * IN, rng=np.random.default_rng(1))
    f = big.frf.freq
    sel = (f > 0) & (f <= 20)
    worst_db = 0.0
    worst_ms = 0.0
    for i, name in enumerate(NAMES):
        a, b = ident_small.frf.H[sel, i, i], big.frf.H[sel, i, i]
        worst_db = max(worst_db, np.max(np.abs(20 * np.log10(np.abs(b) / np.abs(a)))))
        worst_ms = max(
            worst_ms, abs(big.metrics[name]["delay_ms"] - ident_small.metrics[name]["delay_ms"])
        )
    assert worst_db >= 1.0 or worst_ms >= 2.0
    assert sum(big.events["valve_saturated"].values()) > 0  # the mechanism: valve saturation


def test_payload_pulls_the_y1_resonance_into_the_band(system_6dof):
    # oil-column natural frequencies sqrt(K/M) [4.7] of the platen (with the payload) on the
    # six blocked actuators, from an independent assembly of M and K
    bare = virtual_lab_from_config({}, system_6dof, payload=False).oil_column_modes()
    loaded = virtual_lab_from_config({}, system_6dof, payload=True).oil_column_modes()
    assert bare["ty"] > 30.0 > loaded["ty"]
    for key in ("tx", "tz"):
        assert bare[key] > loaded[key] > 30.0
    assert bare["ty"] < bare["tx"] < bare["tz"]  # one, two and three actuators per axis


def test_payload_changes_y1_dynamics_most(system_6dof, ident_small):
    lab = virtual_lab_from_config({}, system_6dof, payload=False).open()
    bare = identify_transfer_system(lab, rms=0.02 * IN, rng=np.random.default_rng(1))
    f = bare.frf.freq
    sel = (f >= 10) & (f <= 30)
    change = {
        n: np.max(
            np.abs(
                20 * np.log10(np.abs(ident_small.frf.H[sel, i, i]) / np.abs(bare.frf.H[sel, i, i]))
            )
        )
        for i, n in enumerate(NAMES)
    }
    others = max(v for k, v in change.items() if k != "Y1")
    assert change["Y1"] > others  # the source's Fig. 4.13: Y1 changes most
    shift = {n: ident_small.metrics[n]["delay_ms"] - bare.metrics[n]["delay_ms"] for n in NAMES}
    assert shift["Y1"] > 1.0 and shift["Y1"] > 2 * max(v for k, v in shift.items() if k != "Y1")


def test_frf_metrics_on_a_pure_delay_and_first_order_lag():
    f = np.linspace(0.125, 60, 480)
    tau = 0.027
    h = np.exp(-2j * np.pi * f * tau)
    m = frf_metrics(f, h)
    assert m["delay_ms"] == pytest.approx(27.0, abs=1e-6)
    assert m["mag_drop_db"] == pytest.approx(0.0, abs=1e-9)
    lag = 1 / (1 + 1j * f / 3.0)
    m = frf_metrics(f, lag)
    expected = 10 * np.log10((1 + (30 / 3) ** 2) / (1 + (1 / 3) ** 2))
    assert m["mag_drop_db"] == pytest.approx(expected, abs=0.05)
