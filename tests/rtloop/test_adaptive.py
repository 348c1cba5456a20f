"""The adaptive feedforward in the compiled loop (:mod:`rths.rtloop.adaptive`).

Oracles: the fixed loop itself (an adaptive loop that never adapts sends bit-identical
commands), the pre-filter's transfer function run through ``scipy.signal.lfilter``, a fixed
loop whose compensator is the trust region's corner built as a compensator (the gate), the
linear lab's known actuator (the in-run tracking estimate), the batch least squares of the
same regression on the run's own record.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.signal
from rtloop_helpers import linear_config, linear_dict

from rths.errors import ConfigError
from rths.io.config import AdaptationConfig, config_from_dict
from rths.io.records import read_run
from rths.models.lti import TransferFunction
from rths.report.run_report import in_loop_transfer
from rths.rtloop.adaptive import REVERT_S
from rths.rtloop.gate import MAX_NARROWINGS, NARROWING_STEP
from rths.rtloop.session import RTHSSession
from rths.transfer.compensation import Compensator
from rths.transfer.prefilter import prefilter_tf

# the gate policy these tests were designed with (the default was 1/s before the one verdict
# made it 0): they test the adaptation and the corners, not the policy
SAFETY = {"stuck_s": 1e4, "gate_growth_per_s": 1.0}


def _adaptive_config(kind="6dof", adaptation=None, **kw):
    d = linear_dict(kind, safety=SAFETY, **kw)
    d.setdefault("compensation", {})["adaptive"] = True
    if adaptation:
        d["compensation"]["adaptation"] = adaptation
    return config_from_dict(d, "adaptive-test")


def _theta(rec, acts, n_c=3):
    """The recorded coefficients ``(n_samples, n_act, n_c)``."""
    return np.stack(
        [np.column_stack([rec.channel(f"theta_{a}_{j}") for j in range(n_c)]) for a in acts],
        axis=1,
    )


def test_a_loop_that_never_adapts_sends_the_fixed_loops_commands_bit_for_bit(tmp_path):
    fixed = RTHSSession(linear_config("6dof", safety=SAFETY))
    r0 = fixed.run(tmp_path / "fixed.h5", duration_s=12.0)
    frozen = RTHSSession(_adaptive_config(adaptation={"settle_s": 1e6}))
    r1 = frozen.run(tmp_path / "frozen.h5", duration_s=12.0)
    a, b = read_run(r0.record), read_run(r1.record)
    assert a.n_samples == b.n_samples > 12 * 1024
    for name in a.channel_names if hasattr(a, "channel_names") else [c.name for c in a.channels]:
        np.testing.assert_array_equal(a.channel(name), b.channel(name), err_msg=name)
    law = frozen.setup.adaptive
    assert law.n_bands == 4  # the example's four in-plane modes each have their band
    th = _theta(b, frozen.setup.actuators, law.theta0.shape[1])
    np.testing.assert_array_equal(th, np.broadcast_to(law.design[0], th.shape))
    assert set(np.unique(b.channel("adapt_status"))) == {0.0, 5.0}


def _band_oracle(f_k, half_width, fs, x):
    """``B_k x`` and ``Q_k x`` of one mode band by scipy: the peak filter of unit gain at
    ``f_k``, and it turned by +90° there (the first-order all-pass ``(c + z⁻¹)/(1 + c z⁻¹)``
    with −90° at ``f_k``, negated)."""
    b, a = scipy.signal.iirpeak(f_k, 1 / (2 * half_width), fs=fs)
    yb = scipy.signal.lfilter(b, a, x)
    t = np.tan(np.pi * f_k / fs)
    c = (t - 1) / (t + 1)
    return yb, -scipy.signal.lfilter([c, 1.0], [1.0, c], yb)


def test_the_pre_filter_in_the_loop_is_its_transfer_function(tmp_path):
    s = RTHSSession(_adaptive_config(adaptation={"settle_s": 1e6}))
    law = s.setup.adaptive
    bands = np.ravel([[0.025 * (k + 1) * (-1) ** k, 0.02 * (k + 1)] for k in range(law.n_bands)])
    theta0 = np.tile(np.r_[0.9, 0.15, -0.05, bands], (s.setup.n_act, 1))
    s.setup.adaptive = dataclasses.replace(law, theta0=theta0)
    res = s.run(tmp_path / "pre.h5", duration_s=6.0)
    np.testing.assert_array_equal(s.setup.adaptive.theta0, theta0)  # inside the trust region
    rec = read_run(res.record)
    moving = rec.channel("mode") <= 1
    fs = s.setup.fs
    for a in ("X1", "Z2"):
        xd = rec.channel(f"xd_{a}")
        num, den = prefilter_tf(theta0[0, :3], law.d1, law.lp)
        expect = scipy.signal.lfilter(num, den, xd)
        for k, f_k in enumerate(law.mode_hz):
            yb, yq = _band_oracle(f_k, law.settings.band_half_width, fs, xd)
            expect += theta0[0, 3 + 2 * k] * yb + theta0[0, 4 + 2 * k] * yq
        cmd = rec.channel(f"cmd_{a}")  # no compensator, K = 0: u = Θ(z) x_d
        scale = np.max(np.abs(expect))
        assert scale > 1e-5
        np.testing.assert_allclose(cmd[moving], expect[moving], rtol=0, atol=1e-9 * scale)
    # the state space the gate judges is the same filter
    ss = s.setup.adaptive.prefilter()
    f = np.array([0.7, *law.mode_hz, 20.0])
    H = ss.frequency_response(f)[:, 0, 0]
    from rths.transfer.prefilter import prefilter_response

    np.testing.assert_allclose(H, prefilter_response(theta0, law.d1, law.lp, f, fs,
                                                     law.bands)[:, 0], rtol=1e-9)  # fmt: skip


def test_a_mode_band_is_a_gain_and_a_phase_at_its_resonance():
    """At its centre ``B_k = 1`` and ``Q_k = j``: ``1 + a + j b`` there; far from it both
    vanish (DC) or fall off (20 dB per decade or faster above)."""
    from rths.transfer.mode_bands import band_coefficients, band_response

    fs = 1024.0
    f_k = np.array([1.6, 6.2, 13.3])
    bands = band_coefficients(f_k, fs, 0.08)
    B, Q = band_response(bands, f_k, fs)
    np.testing.assert_allclose(np.diag(B), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.diag(Q), 1j, atol=1e-12)
    B0, Q0 = band_response(bands, np.array([0.0, 10 * 13.3]), fs)
    np.testing.assert_allclose(B0[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(Q0[0], 0.0, atol=1e-12)
    assert np.all(np.abs(B0[1]) < 0.1) and np.all(np.abs(Q0[1]) < 0.1)
    # half power at ±8 % (the analogue design's, bilinear: within a few per mille)
    Bh, _ = band_response(bands[1:2], f_k[1] * np.array([1 / 1.08, 1.08]), fs)
    np.testing.assert_allclose(np.abs(Bh[:, 0]) ** 2, 0.5, atol=0.03)


def test_the_estimation_band_passes_are_narrow_at_the_mode_with_a_floor_in_hz():
    """The kernel's estimation band-passes ``E_k``: half width ``max(estimation_width ×
    band_half_width, floor / f_k)`` (±1 % by default, 0.05 Hz at least); unit gain and zero
    phase at ``f_k``; half power a bandwidth ``2 w_k f_k`` apart (``iirpeak``'s definition,
    ``Q = f_k / bandwidth``; found here by root finding on the response); the impulse
    response's decay time ``1/(2π f_k w_k)`` of the analogue prototype (within 1 %), so the
    floor bounds every band's ringing at ``1/(2π × 0.05 Hz)`` = 3.2 s."""
    from scipy.optimize import brentq

    from rths.io.config import AdaptationConfig
    from rths.rtloop.adaptive import build_adaptive_law
    from rths.rtloop.kernel import run_schedule
    from rths.transfer.mode_bands import band_response

    fs = 1024.0
    f_k = np.array([1.3, 4.26, 6.2, 10.0])
    law = build_adaptive_law(AdaptationConfig(), fs=fs, band_hz=(0.5, 20.0),
                             predicted_rms=np.full(1, 1e-3), detector_limit=5e-3,
                             mode_hz=f_k)  # fmt: skip
    want = np.array([0.05 / 1.3, 0.05 / 4.26, 0.01, 0.01])
    np.testing.assert_allclose(law.estimation_half_widths, want, rtol=1e-12)
    eb = law.params(run_schedule(fs, ramp_up_s=1.0, duration_s=10.0, ramp_down_s=1.0)).ebands
    z1 = np.exp(-2j * np.pi * f_k / fs)
    E = (eb[:, 0] + eb[:, 1] * z1 + eb[:, 2] * z1**2) / (1 + eb[:, 3] * z1 + eb[:, 4] * z1**2)
    np.testing.assert_allclose(E, 1.0, atol=1e-12)
    rows = np.column_stack([eb[:, 0], eb[:, 2], eb[:, 3], eb[:, 4], np.zeros(4)])
    for k, (fk, wk) in enumerate(zip(f_k, want, strict=True)):

        def half(f, k=k):
            return np.abs(band_response(rows[k : k + 1], np.array([f]), fs)[0][0, 0]) ** 2 - 0.5

        lo, hi = brentq(half, 0.5 * fk, fk, xtol=1e-12), brentq(half, fk, 1.5 * fk, xtol=1e-12)
        assert hi - lo == pytest.approx(2 * wk * fk, rel=1e-6)
        tau = -2.0 / (fs * np.log(eb[k, 4]))  # pole radius² = a2
        assert tau == pytest.approx(1 / (2 * np.pi * fk * wk), rel=0.01)
        assert tau <= 1 / (2 * np.pi * 0.05) * 1.01
    # the earlier ±4 %: estimation_width 0.5, no floor
    wide = build_adaptive_law(AdaptationConfig(estimation_width=0.5, estimation_floor_hz=0.0),
                              fs=fs, band_hz=(0.5, 20.0), predicted_rms=np.full(1, 1e-3),
                              detector_limit=5e-3, mode_hz=f_k)  # fmt: skip
    np.testing.assert_allclose(wide.estimation_half_widths, 0.04, rtol=1e-12)
    with pytest.raises(ValueError, match="estimation_floor_hz"):
        build_adaptive_law(AdaptationConfig(estimation_floor_hz=0.7), fs=fs,
                           band_hz=(0.5, 20.0), predicted_rms=np.full(1, 1e-3),
                           detector_limit=5e-3, mode_hz=f_k)  # fmt: skip


def test_the_gate_judges_the_worst_corner_of_the_trust_region():
    wide = {"trust_below": [0.9, 0.6, 0.3], "trust_above": [0.9, 0.6, 0.3], "mode_bands": False}
    s = RTHSSession(_adaptive_config(adaptation=wide, wn_hz=60.0))
    fixed = RTHSSession(linear_config("6dof", safety=SAFETY, wn_hz=60.0))
    g_fixed, g_adapt = fixed.gate(), s.gate()
    assert g_adapt.worst_at.startswith("corner")
    assert g_adapt.spectral_radius > g_fixed.spectral_radius
    # the same corner as a fixed loop's compensator (C = Θ(z) as a transfer function)
    label = g_adapt.worst_at.split("[")[1].split("]")[0]
    label = np.array([float(v) for v in label.split(",")])  # the first actuator's row
    law = s.setup.adaptive  # as the gate left it (narrowed if a corner failed)
    corner = min(law.corners(), key=lambda c: np.max(np.abs(c[0] - label)))
    fs = s.setup.fs
    names = s.setup.actuators
    ident = Compensator.identity(names, fs)
    ff = tuple(
        TransferFunction(*prefilter_tf(row, law.d1, law.lp), 1.0 / fs) for row in corner
    )  # each actuator its own row: the narrowing is by actuator group
    comp = dataclasses.replace(ident, feedforward=ff)
    as_fixed = RTHSSession(linear_config("6dof", safety=SAFETY, wn_hz=60.0), compensator=comp)
    g_corner = as_fixed.gate()
    assert g_corner.spectral_radius == pytest.approx(g_adapt.spectral_radius, rel=1e-9, abs=1e-9)


def test_the_gate_narrows_a_trust_region_whose_corners_it_would_refuse():
    """A 60 Hz table: ±0.2 of lead and ±0.1 of curvature reach a corner whose growth band
    is above the gate's limit; the gate narrows the region by ``NARROWING_STEP`` until
    every corner passes (one actuator: one group), and the region one step wider is
    refused at a corner (so it narrowed no more than needed)."""
    widths = np.array([0.25, 0.2, 0.1])

    def session(w):
        cfg = _adaptive_config(
            "uniaxial", wn_hz=60.0,
            adaptation={"trust_below": list(w), "trust_above": list(w), "mode_bands": False},
        )  # fmt: skip
        return RTHSSession(cfg)

    s = session(widths)
    before = s.setup.adaptive
    gate = s.gate()
    steps = [NARROWING_STEP**k for k in range(1, MAX_NARROWINGS + 1)]
    assert gate.passed and set(gate.trust_scale) == {"X1"}
    scale = gate.trust_scale["X1"]
    assert min(abs(scale - v) for v in steps) < 1e-12 and gate.smallest_trust_scale == scale
    after = s.setup.adaptive
    np.testing.assert_allclose(after.hi - [1, 0, 0], scale * (before.hi - [1, 0, 0]))
    np.testing.assert_allclose(after.lo - [1, 0, 0], scale * (before.lo - [1, 0, 0]))
    assert s.setup.params(s.setup.schedule(s.config.run)).adapt.hi[0, 1] == pytest.approx(
        0.2 * scale
    )
    wider = session(widths * scale / NARROWING_STEP).gate()
    assert wider.smallest_trust_scale < 1.0  # one step wider, a corner was refused again
    tight = session(widths * scale).gate()
    assert tight.passed and tight.trust_scale == {"X1": 1.0}


def test_adaptation_settings_are_read_and_bad_ones_refused():
    cfg = _adaptive_config(adaptation={"memory_s": 5.0, "trust_above": [0.1, 0.1, 0.05]})
    assert cfg.compensation.adaptive and cfg.compensation.adaptation.memory_s == 5.0
    bad_ones = (
        {"trust_below": [0.1, -0.1, 0.05]},
        {"memory_s": 0},
        {"growth": 0.5},
        {"guard": 1},
        {"estimation_width": 0},
        {"estimation_width": 1.5},
        {"estimation_floor_hz": -0.1},
    )
    for bad in bad_ones:
        with pytest.raises(ConfigError) as exc:
            _adaptive_config(adaptation=bad)
        assert "compensation.adaptation" in str(exc.value)


def test_the_in_run_tracking_estimate_is_unbiased_on_a_linear_lab(tmp_path):
    """With the feedback gain the LVDT noise reaches x_d; the drive as instrument still
    gives the table's in-loop tracking A(1 + K)/(1 + A K) (A the known actuator)."""
    wn_hz = 150.0
    d = linear_dict("uniaxial", wn_hz=wn_hz, safety=SAFETY)
    d["lab"]["converters"] = {"lvdt": {"range": 0.1, "noise": 2e-5}}
    cfg = config_from_dict(d, "iv")
    K = 0.3
    ident = Compensator.identity(["X1"], cfg.test.loop_rate_hz)
    s = RTHSSession(cfg, compensator=dataclasses.replace(ident, feedback_gain=np.array([K])))
    res = s.run(tmp_path / "iv.h5", duration_s=150.0)
    assert not res.outcome.aborted
    rec = read_run(res.record)
    fs = rec.fs
    sl = slice(res.n_up + 4 * 1024, res.n_end)
    f, A_pose = in_loop_transfer(rec, s.setup, sl, 4096)
    M = s.setup.J @ s.setup.Gq
    A_est = (M @ A_pose @ np.linalg.pinv(M))[:, 0, 0]
    sj = 2j * np.pi * f
    wn = 2 * np.pi * wn_hz
    act = wn**2 / (sj**2 + 1.4 * wn * sj + wn**2) * np.exp(-sj * (s.backend.io_delay + 0.5) / fs)
    truth = act * (1 + K) / (1 + act * K)
    band = (f > 1.0) & (f < 15.0)
    err = A_est[band] / truth[band]
    assert np.max(np.abs(20 * np.log10(np.abs(err)))) < 0.3
    assert np.max(np.abs(np.angle(err, deg=True))) < 2.0


def test_adaptation_takes_the_lag_out_of_a_slow_table(tmp_path):
    """No compensator on a 200 Hz table: the adaptive run tracks far better than the fixed
    one, and the filtered tracking error's correlation with the lead regressor (the normal
    equations of the criterion, computed with numpy on the record) has fallen from strong
    to small (the curvature term converges more slowly: still moving after 60 s)."""
    dur = 60.0
    fixed = RTHSSession(linear_config("uniaxial", wn_hz=200.0, safety=SAFETY))
    r0 = fixed.run(tmp_path / "fixed.h5", duration_s=dur)
    s = RTHSSession(_adaptive_config("uniaxial", wn_hz=200.0, adaptation={"memory_s": 5.0}))
    r1 = s.run(tmp_path / "adaptive.h5", duration_s=dur)
    assert not (r0.outcome.aborted or r1.outcome.aborted)
    a, b = read_run(r0.record), read_run(r1.record)
    tail = slice(r1.n_end - 20 * 1024, r1.n_end)
    law = s.setup.adaptive
    b_, a_ = law.lp[:3], np.r_[1.0, law.lp[3:]]

    def L(x):
        return scipy.signal.lfilter(b_, a_, x)

    def check(rec):
        xd, xm = rec.channel("xd_X1"), rec.channel("lvdt_X1")
        y = L(L(xd))
        psi = np.column_stack([L(xd), np.r_[0, np.diff(y)] * law.d1,
                               np.r_[0, 0, np.diff(y, 2)] * law.d1**2])[tail]  # fmt: skip
        e = (L(xd) - L(xm))[tail]
        corr = psi.T @ e / (np.linalg.norm(psi, axis=0) * np.linalg.norm(e))
        return np.std(e) / np.std(L(xd)[tail]), corr

    err_fixed, corr_fixed = check(a)
    err_adapt, corr_adapt = check(b)
    assert err_adapt < 0.5 * err_fixed, (err_fixed, err_adapt)
    assert abs(corr_fixed[1]) > 0.5, corr_fixed
    assert abs(corr_adapt[1]) < 0.5 * abs(corr_fixed[1]), (corr_fixed, corr_adapt)
    final = _theta(b, ["X1"])[r1.n_end - 1, 0]
    assert final[1] > 0.05  # the lead the lagging table needs


def test_rths_run_adaptive_json_reports_the_final_coefficients(tmp_path):
    import json

    from rtloop_helpers import write_linear_toml
    from typer.testing import CliRunner

    from rths.cli.main import app

    cfg = write_linear_toml(
        tmp_path / "lin.toml", "uniaxial", wn_hz=200.0, safety=SAFETY, run={"settle_s": 2.0}
    )
    out = tmp_path / "out"
    res = CliRunner().invoke(
        app, ["run", str(cfg), "--out", str(out), "--duration", "30", "--adaptive", "--json"]
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout[res.stdout.index("{") :])
    coef = doc["adaptive"]["coefficients"]["X1"]
    rec = read_run(out / "run.h5")
    n_c = len(coef["final"])
    assert n_c == 3 + 2 * len(doc["adaptive"]["mode_hz"]) > 3
    final = [rec.channel(f"theta_X1_{j}")[-1] for j in range(n_c)]
    np.testing.assert_allclose(coef["final"], final)
    np.testing.assert_allclose(coef["moved"], np.subtract(final, np.eye(n_c)[0]))
    assert coef["moved"][1] > 0.01  # the 200 Hz table lags: the lead moved
    assert "resonances" in doc and "adaptive" in json.loads((out / "summary.json").read_text())
    # the trust region per actuator: the gate's scale, the record's, the report's bounds
    scale = doc["gate"]["trust_scale"]
    assert list(scale) == ["X1"] and doc["gate"]["trust_scale_smallest"] == scale["X1"]
    assert rec.metadata["gate"]["trust_scale"] == scale
    st = AdaptationConfig()
    n_b = len(doc["adaptive"]["mode_hz"])
    below = np.concatenate([st.trust_below, np.tile(st.band_trust[:2], n_b)])
    above = np.concatenate([st.trust_above, np.tile(st.band_trust[::2], n_b)])
    design = np.eye(n_c)[0]
    np.testing.assert_allclose(coef["trust_lo"], design - scale["X1"] * below, rtol=1e-12)
    np.testing.assert_allclose(coef["trust_hi"], design + scale["X1"] * above, rtol=1e-12)
    assert doc["adaptive"]["trust_lo"] == {"X1": coef["trust_lo"]}
    assert "trust region" in (out / "index.html").read_text()


def test_a_wrong_initial_compensator_freezes_reverts_and_ends_safely(tmp_path):
    """A compensator that lags six samples where it should lead: the gate refuses it (at a
    corner of the trust region); forced, the envelope grows, adaptation reverts to the
    last safe set (the start: no checkpoint has passed) and holds, the detector aborts and
    the table ramps to neutral; every step is an event."""
    cfg = _adaptive_config()
    fs = cfg.test.loop_rate_hz
    names = ["X1", "X2", "Y1", "Z1", "Z2", "Z3"]
    num, den = np.zeros(7), np.zeros(7)
    num[-1], den[0] = 1.0, 1.0  # z⁻⁶
    ident = Compensator.identity(names, fs)
    wrong = dataclasses.replace(
        ident, feedforward=tuple(TransferFunction(num, den, 1.0 / fs) for _ in names)
    )
    s = RTHSSession(cfg, compensator=wrong)
    gate = s.gate()
    assert not gate.passed and gate.worst_at.startswith("corner")
    res = s.run(tmp_path / "wrong.h5", duration_s=60.0, force=True)
    assert res.outcome.aborted and res.outcome.abort_reason == "instability detected"
    rec = read_run(res.record)
    kinds = [e["kind"] for e in rec.events]
    assert "adapt_start" in kinds and "adapt_revert" in kinds
    assert kinds.index("adapt_start") < kinds.index("adapt_revert") < kinds.index("abort")
    t_rev = next(e["time_s"] for e in rec.events if e["kind"] == "adapt_revert")
    k_rev = round(t_rev * fs)
    design = s.setup.adaptive.design[0]
    th = _theta(rec, names, design.size)
    assert np.max(np.abs(th[k_rev - 1] - design)) > 1e-3  # it had moved
    status = rec.channel("adapt_status")
    k_abort = round(res.outcome.abort_time_s * fs)
    # back to the start by a first-order move (time constant REVERT_S), not a jump
    dist = np.max(np.abs(th[k_rev:k_abort] - design), axis=(1, 2))  # from the revert
    assert np.all(np.diff(dist) <= 0)
    n = np.arange(dist.size)
    bound = dist[0] * np.exp(-np.maximum(n - 1, 0) / (REVERT_S * fs)) * (1 + 1e-6) + 1e-15
    assert np.all(dist <= bound)
    assert k_abort - k_rev > 0.3 * fs and dist[round(0.3 * fs)] < 0.06 * dist[0]
    assert np.all(status[k_rev + 1 : k_abort] == 3)  # frozen after the revert
    mode = rec.channel("mode")
    assert mode[-1] == 3
    for a in names:
        assert rec.channel(f"cmd_{a}")[-1] == 0.0


def test_a_revert_moves_the_coefficients_to_the_last_safe_set_without_a_jump():
    """The guard's revert: the estimate restarts at the last safe set at once, the applied
    coefficients follow it first order (time constant REVERT_S) while frozen — a jump of θ
    would be a step of the command."""
    from rths.io.config import AdaptationConfig
    from rths.rtloop.adaptive import build_adaptive_law
    from rths.rtloop.kernel import (
        _adaptive_update,
        _new_adaptive_state,
        _revert,
        run_schedule,
    )

    law = build_adaptive_law(AdaptationConfig(), fs=1024.0, band_hz=(0.5, 20.0),
                             predicted_rms=np.full(2, 1e-3), detector_limit=5e-3)  # fmt: skip
    a = law.params(run_schedule(1024.0, ramp_up_s=1.0, duration_s=10.0, ramp_down_s=1.0))
    safe = law.theta0 + np.array([0.1, 0.2, 0.05])
    ad = _new_adaptive_state(a)
    ad.safe[:] = safe
    ad.theta[:] = law.theta0 + np.array([0.2, 0.35, -0.05])
    before = ad.theta.copy()
    _revert(0, a, ad)
    np.testing.assert_array_equal(ad.est, safe)
    np.testing.assert_array_equal(ad.theta, before)  # moved while frozen, not jumped
    ad.ast[0], ad.ast[2] = 3, 10**9  # frozen after the revert, hold not over
    z = np.zeros(2)
    for k in range(1, 308):
        _adaptive_update(a.n_start + k, 0, a, ad, z, z, z)
    assert a.revert_follow == pytest.approx(1 - np.exp(-1 / (REVERT_S * 1024.0)))
    np.testing.assert_allclose(
        ad.theta - safe, (before - safe) * (1 - a.revert_follow) ** 307, atol=1e-15
    )


def test_the_gate_judges_a_finite_set_of_worst_case_corners_with_mode_bands():
    """With n mode bands: the polynomial's 8 corners alone and with every band at the same
    one of its 4 corners, and each band alone at its 4: 40 + 4 n corners of the box, all
    distinct, the polynomial's 8 among them (the 3-coefficient box's corners are its 8)."""
    from rths.transfer.prefilter import design_coefficients, trust_region, trust_region_corners

    n_b = 4
    design = np.tile(design_coefficients(n_b), (2, 1))
    widths_lo = np.r_[0.25, 0.2, 0.1, np.tile([0.15, 0.1], n_b)]
    widths_hi = np.r_[0.25, 0.4, 0.1, np.tile([0.15, 0.1], n_b)]
    lo, hi = trust_region(design, widths_lo, widths_hi)
    corners = trust_region_corners(lo, hi)
    assert len(corners) == 40 + 4 * n_b
    rows = {tuple(np.round(c[0], 12)) for c in corners}
    assert len(rows) == len(corners)
    for c in corners:
        assert np.all(c >= lo - 1e-15) and np.all(c <= hi + 1e-15)
        np.testing.assert_array_equal(c[0], c[1])  # every actuator at the same corner
        on_edge = np.isclose(c, lo) | np.isclose(c, hi) | np.isclose(c, design)
        assert on_edge.all()
    poly = trust_region_corners(lo[:, :3], hi[:, :3])
    assert len(poly) == 8
    for p in poly:
        assert any(np.allclose(c[:, :3], p) and np.allclose(c[:, 3:], 0) for c in corners)


def test_the_fit_recovers_a_correction_the_structure_can_make_exactly():
    """A tracking that is exactly the inverse of a pre-filter of the structure,
    ``Â = 1/Θ*``: the weighted least squares returns ``Θ*`` (any positive weight), and a
    pure band error ``Â = (1 + g) e^{jφ}`` near one resonance is undone there."""
    from rths.transfer.mode_bands import band_coefficients
    from rths.transfer.prefilter import correction_basis, fit_correction, prefilter_lowpass

    fs, d1 = 1024.0, 1024.0 / (2 * np.pi * 10.0)
    lp = prefilter_lowpass(40.0, fs)
    f_k = [1.7, 5.4, 7.1, 13.3]
    bands = band_coefficients(f_k, fs, 0.08)
    f = np.linspace(0.5, 20.0, 600)
    truth = np.array([[0.97, 0.03, -0.02, 0.05, -0.04, 0.02, 0.06, -0.03, 0.01, 0.04, 0.07]])
    Phi = correction_basis(f, d1=d1, lp=lp, bands=bands, fs=fs)
    A = 1 / (Phi @ truth.T)
    w = np.abs(np.sin(f))[:, None] + 0.1
    th = fit_correction(f, A, w, d1=d1, lp=lp, bands=bands, fs=fs, ridge=0.0)
    np.testing.assert_allclose(th, truth, atol=1e-9)
    # bounded: the same answer when it lies inside the bounds
    th_b = fit_correction(f, A, w, d1=d1, lp=lp, bands=bands, fs=fs, ridge=0.0,
                          bounds=(truth - 0.1, truth + 0.1))  # fmt: skip
    np.testing.assert_allclose(th_b, truth, atol=1e-7)


def test_the_mode_bands_converge_to_the_analytic_correction_of_a_known_table(tmp_path):
    """A 300 Hz linear table with a known ripple at the uniaxial test's second resonance
    ``f₂`` (a pole pair over a zero pair, ζ 0.22 over 0.2: −0.8 dB, ±2.6° around it) that no
    broadband coefficient can undo: after 90 s the adapted ``A Θ`` at ``f₂`` is 1 to a tenth
    of the table's own error there, ``Θ(f₂) → 1/A(f₂)`` (``A`` the analytic actuator with the
    I/O delay and the hold's half sample), and no other band is made worse. The ripple's
    phase varies across the band: the earlier ±4 % estimation band-pass left +0.9° at ``f₂``
    (0.133 of the error), the ±1 % one +0.5° (0.076): it weighs the error at ``f₂`` itself."""
    from rths.transfer.prefilter import prefilter_response

    d = linear_dict("uniaxial", safety=SAFETY)
    d.setdefault("compensation", {})["adaptive"] = True
    probe = RTHSSession(config_from_dict(d, "probe")).setup.adaptive
    f2 = probe.mode_hz[1]
    wn, w1 = 2 * np.pi * 300.0, 2 * np.pi * f2
    num = np.polymul([wn**2], [1.0, 2 * 0.2 * w1, w1**2])
    den = np.polymul([1.0, 1.4 * wn, wn**2], [1.0, 2 * 0.22 * w1, w1**2])
    d["lab"]["linear"]["X1"] = {"num": num.tolist(), "den": den.tolist(), "delay": 0.0}
    s = RTHSSession(config_from_dict(d, "ripple"))
    res = s.run(tmp_path / "bands.h5", duration_s=90.0)
    assert not res.outcome.aborted
    law = s.setup.adaptive  # as the gate left it
    rec = read_run(res.record)
    fs = s.setup.fs
    th = _theta(rec, ["X1"], law.theta0.shape[1])[res.n_end - 1]
    f = np.array(law.mode_hz)
    sj = 2j * np.pi * f
    act = np.polyval(num, sj) / np.polyval(den, sj) * np.exp(-sj * (s.backend.io_delay + 0.5) / fs)
    theta = prefilter_response(th, law.d1, law.lp, f, fs, law.bands)[:, 0]
    before, after = np.abs(act - 1), np.abs(act * theta - 1)
    assert before[1] > 0.05 and after[1] < 0.1 * before[1], (before, after)
    assert np.all(after <= np.maximum(before, 0.01)), (before, after)


def test_adaptation_pauses_while_the_table_cannot_follow():
    """A table that stops following (x_m held at 0 for 1 s, as a valve at full opening
    falls behind): the actuator's adaptation pauses from the sample its filtered error's
    envelope passes the level until ``lost_hold_s`` after it falls back — the crossing
    samples from scipy's filters of the same signals — with one event, and resumes."""
    from rths.io.config import AdaptationConfig
    from rths.rtloop.adaptive import build_adaptive_law
    from rths.rtloop.kernel import ADAPT_STATUS, _adaptive_update, _new_adaptive_state, run_schedule

    fs, ref = 1024.0, 1e-3
    law = build_adaptive_law(AdaptationConfig(mode_bands=False), fs=fs, band_hz=(0.5, 20.0),
                             predicted_rms=np.full(1, ref), detector_limit=5e-3)  # fmt: skip
    a = law.params(run_schedule(fs, ramp_up_s=1.0, duration_s=20.0, ramp_down_s=1.0))
    ad = _new_adaptive_state(a)
    n = round(12 * fs)
    t = np.arange(n) / fs
    xd = ref * np.sqrt(2) * np.sin(2 * np.pi * 3.0 * t)
    xm = 0.9 * xd  # a gain error the estimate corrects
    stuck = (t >= 6.0) & (t < 7.0)
    xm[stuck] = 0.0
    est = np.empty((n, 3))
    updates = np.empty(n, np.int64)
    status = np.empty(n, np.int64)
    kfb = np.zeros(1)
    for k in range(n):
        _adaptive_update(k, 0, a, ad, xd[k : k + 1], xm[k : k + 1], kfb)
        est[k], updates[k], status[k] = ad.est[0], ad.ast[6], ad.ast[0]
    # the oracle: the same error (L on both sides, scaled) and envelope by scipy
    b, den = a.lp[:3], np.r_[1.0, a.lp[3:]]
    e = (scipy.signal.lfilter(b, den, xd) - scipy.signal.lfilter(b, den, xm)) / ref
    env = scipy.signal.lfilter([1 - a.s_alpha], [1, -a.s_alpha], e**2)
    over = np.flatnonzero(env > a.s_level**2)
    k0, k1 = over[0], over[-1] + a.s_hold  # the pause: [k0, k1)
    assert a.n_start < k0 < round(6.1 * fs) and k1 == over[-1] + round(2.0 * fs)
    assert np.all(np.diff(updates[k0 - 1 : k1]) == 0)  # no update while paused
    assert np.all(np.diff(updates[a.n_start + 1 : k0]) == 1)  # one per sample before
    assert np.all(np.diff(updates[k1:]) == 1)  # and after
    np.testing.assert_array_equal(est[k0:k1], np.broadcast_to(est[k0 - 1], (k1 - k0, 3)))
    assert np.max(np.abs(est[-1] - est[k0 - 1])) > 1e-3  # it adapts again after
    assert set(status[k0:k1]) == {6} and ADAPT_STATUS[6].startswith("paused")
    ev = ad.events[: ad.ast[3]]
    lost = ev[ev[:, 1] == 5]
    assert lost.shape[0] == 1 and lost[0, 0] == k0 and lost[0, 2] == 0
    assert lost[0, 3] == pytest.approx(np.sqrt(env[k0]) / a.s_level)


def test_the_guard_judges_growth_only_on_the_actuators_it_drives():
    """Two actuators, the second hardly driven (predicted 1e-6 of the first: the law does not
    adapt it). x_d tripling at 6 s reverts at the next checkpoint's growth test on the
    driven one; on the undriven one (its noise) it does not."""
    from rths.io.config import AdaptationConfig
    from rths.rtloop.adaptive import build_adaptive_law
    from rths.rtloop.kernel import _adaptive_update, _new_adaptive_state, run_schedule

    fs = 1024.0
    pred = np.array([1e-3, 1e-9])
    law = build_adaptive_law(AdaptationConfig(mode_bands=False), fs=fs, band_hz=(0.5, 20.0),
                             predicted_rms=pred, detector_limit=np.full(2, 1e-2))  # fmt: skip
    a = law.params(run_schedule(fs, ramp_up_s=1.0, duration_s=20.0, ramp_down_s=1.0))
    assert list(law.driven) == [True, False]
    t = np.arange(round(9 * fs)) / fs
    base = np.sqrt(2) * np.sin(2 * np.pi * 3.0 * t)
    burst = np.where(t >= 6.0, 3.0, 1.0)

    def reverts(which):
        xd = np.column_stack([pred[0] * base, pred[1] * base])
        xd[:, which] *= burst
        ad = _new_adaptive_state(a)
        kfb = np.zeros(2)
        for k in range(t.size):
            _adaptive_update(k, 0, a, ad, xd[k], 0.95 * xd[k], kfb)
        ev = ad.events[: ad.ast[3]]
        return ev[ev[:, 1] == 2]

    rev = reverts(0)
    assert rev.shape[0] == 1 and rev[0, 2] == 0 and 6 * fs < rev[0, 0] <= 7 * fs + 1
    assert reverts(1).shape[0] == 0


def test_a_bounded_estimate_is_the_bound_constrained_least_squares():
    """The estimator's measurement update with a coefficient past its trust bound: the
    estimate after 4000 measurements of correlated regressors (the curvature and the lead
    move together, as a band's and the broadband terms do) equals scipy's bound-constrained
    least squares of the same data and prior (``lsq_linear``); the free coefficients take up
    the share of the bounded one (they sit far from the unconstrained solution's), which a
    plain clip of the bounded coordinate does not give."""
    import scipy.optimize

    from rths.io.config import AdaptationConfig
    from rths.rtloop.adaptive import build_adaptive_law
    from rths.rtloop.kernel import _new_adaptive_state, _rls_channel, run_schedule

    fs = 1024.0
    law = build_adaptive_law(AdaptationConfig(mode_bands=False), fs=fs, band_hz=(0.5, 20.0),
                             predicted_rms=np.full(1, 1e-3), detector_limit=5e-3)  # fmt: skip
    a = law.params(run_schedule(fs, ramp_up_s=1.0, duration_s=10.0, ramp_down_s=1.0))
    ad = _new_adaptive_state(a)
    design = ad.theta[0].copy()
    lo, hi = design[None] - 0.1, design[None] + 0.1
    rng = np.random.default_rng(7)
    n = 4000
    base = rng.standard_normal((n, 2))
    lead = 0.8 * base[:, 1] + 0.3 * rng.standard_normal(n)
    X = 4.0 * np.column_stack([base[:, 0], base[:, 1], lead])
    truth = design + np.array([0.03, 0.0, -0.16])  # the curvature beyond its bound (-0.1)
    y = X @ truth + 0.01 * rng.standard_normal(n)
    for k in range(n):
        _rls_channel(0, ad, X[k], y[k] - X[k] @ design, 1.0, lo, hi)
    # the oracle: the data and the prior (p0 per coefficient about the design), bounded
    w = 1.0 / np.sqrt(a.p0)
    A = np.vstack([X, w * np.eye(3)])
    b = np.concatenate([y, w * design])
    want = scipy.optimize.lsq_linear(A, b, bounds=(lo[0], hi[0]), tol=1e-12).x
    free = np.linalg.lstsq(A, b, rcond=None)[0]
    assert want[2] == pytest.approx(lo[0, 2]) and free[2] < lo[0, 2]
    assert abs(want[1] - free[1]) > 0.01  # the lead takes up the curvature's share
    assert np.all((want[:2] > lo[0, :2]) & (want[:2] < hi[0, :2]))  # one bound active
    np.testing.assert_allclose(ad.est[0], want, atol=1e-9)


def test_the_pause_after_a_lost_table_outlasts_the_estimation_bands_ringing():
    """With mode bands the pause after a lost table lasts two decay times of the slowest
    estimation band-pass where that is longer than ``lost_hold_s``: the decay times against
    the analytic ``1/(2π f_k w_k)`` of a half width ``w_k`` (the band-passes' own decay is
    the previous estimation test's), the kernel's hold in samples from them."""
    from rths.io.config import AdaptationConfig
    from rths.rtloop.adaptive import build_adaptive_law
    from rths.rtloop.kernel import run_schedule

    fs = 1024.0
    modes = np.array([1.3, 4.26, 6.2, 10.0])

    def law(**kw):
        return build_adaptive_law(AdaptationConfig(**kw), fs=fs, band_hz=(0.5, 20.0),
                                  predicted_rms=np.full(1, 1e-3), detector_limit=5e-3,
                                  mode_hz=modes)  # fmt: skip

    a = law()
    tau = 1.0 / (2 * np.pi * modes * a.estimation_half_widths)
    np.testing.assert_allclose(a.estimation_decay_s, tau, rtol=0.01)
    # the floor (0.05 Hz) sets the slowest: 2 × 1/(2π · 0.05) = 6.4 s > lost_hold_s = 2 s
    assert a.lost_hold_s == pytest.approx(2.0 / (2 * np.pi * 0.05), rel=0.01)
    params = a.params(run_schedule(fs, ramp_up_s=1.0, duration_s=20.0, ramp_down_s=1.0))
    assert params.s_hold == round(a.lost_hold_s * fs) > round(2.0 * fs)
    assert law(lost_hold_s=9.0).lost_hold_s == 9.0
    assert law(mode_bands=False).lost_hold_s == 2.0
