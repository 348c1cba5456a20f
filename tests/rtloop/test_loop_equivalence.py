"""The time-domain RTHS loop against its frequency-domain prediction (TPHS with Â).

A uniaxial RTHS test on the noiseless linear virtual lab is run offline; the Welch PSD of
the total lateral virtual ground force in the steady window is compared with
``|O (I + P Â N)⁻¹ P_i|² G_ss`` where ``G_ss`` is the measured PSD of the very stage drive
of the run (same segments, same window) and ``Â`` is built analytically: the actuator
model × the I/O delay × the command hold's half sample (the command computed at tick ``k``
is the numerical model's pose at ``t_k``, its mid-interval output, held from ``t_{k+d}``).

The comparison is made at the coupled system's in-plane modes. (The lateral-only loop also
has two very lightly damped poles of its own, near 2.27 and 6.06 Hz, whose peak heights
differ from the prediction by up to 2.4 dB; they are not asserted here.)
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from rtloop_helpers import linear_config

from rths.analysis.modes import plane_modes
from rths.analysis.substructuring import tphs
from rths.io.records import read_run
from rths.models.substructures import substructure_frfs
from rths.rtloop.session import RTHSSession

WN = 2 * np.pi * 300.0
NPERSEG = 65536  # 64 s segments: Δf = 0.016 Hz resolves the 2 Hz mode (ζ ≈ 0.8 %)


@pytest.mark.slow
def test_offline_loop_matches_the_tphs_prediction_at_the_resonances(tmp_path):
    cfg = linear_config("uniaxial", quiet=True, safety={"stuck_s": 1e4})
    s = RTHSSession(cfg)
    res = s.run(tmp_path / "eq.h5", duration_s=200.0)
    assert not res.outcome.aborted
    rec = read_run(res.record)
    fs = rec.fs
    n0 = res.n_up + round(cfg.run.settle_s * fs)
    n1 = res.n_end
    g = sum(rec.channel(f"num_G{i}x") for i in range(1, 5))[n0:n1]
    stage = rec.channel("stage")[n0:n1]
    np.testing.assert_array_equal(stage, res.drive[n0:n1])  # full excitation in the window
    f, Gyy = scipy.signal.welch(g, fs, nperseg=NPERSEG)
    _, Gss = scipy.signal.welch(stage, fs, nperseg=NPERSEG)
    keep = (f > 0.3) & (f < 30.0)
    f, Gyy, Gss = f[keep], Gyy[keep], Gss[keep]

    fr = substructure_frfs(s.system, f, "lateral")
    assert fr.P.shape[1:] == (1, 1)
    s_ = 2j * np.pi * f
    act = WN**2 / (s_**2 + 1.4 * WN * s_ + WN**2)
    A_act = act * np.exp(-s_ * (s.backend.io_delay + 0.5) / fs)
    Jq = s.setup.J @ s.setup.Gq  # actuator X1 per unit interface tx
    A_hat = np.linalg.pinv(Jq) @ (A_act[:, None, None] * Jq[None])  # (nf, 1, 1)
    gx = [list(s.system.ground_names).index(f"G{i}x") for i in range(1, 5)]

    def transfer(A):
        out = tphs(fr.P, fr.N, fr.Pi, fr.O, A_hat=A).output
        return np.abs(out[:, gx, 0].sum(axis=1)) ** 2  # |H|² per unit stage displacement

    H2, H2_ideal = transfer(A_hat), transfer(None)
    pred, ideal = H2 * Gss, H2_ideal * Gss
    worst, worst_ideal = 0.0, 0.0
    for m in plane_modes(s.system):
        j = int(np.argmin(np.abs(f - m.freq_hz)))
        err = 10 * np.log10(Gyy[j] / pred[j])
        assert abs(err) <= 0.5, f"{m.shape} mode ({f[j]:.3f} Hz): {err:+.2f} dB"
        worst = max(worst, abs(err))
        worst_ideal = max(worst_ideal, abs(10 * np.log10(Gyy[j] / ideal[j])))
    # the comparison is sharp enough to see the transfer system: perfect tracking misses
    assert worst_ideal > 0.5 > worst, (worst, worst_ideal)
