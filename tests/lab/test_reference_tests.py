"""Reference tests on the simulated hardware against the frequency-domain models."""

from __future__ import annotations

import numpy as np
import pytest

from rths.lab.reference import blocked_test, dynamic_stiffness_test, full_system_test
from rths.lab.virtual import virtual_lab_from_config
from rths.models.substructures import assembled_system, coupled_ground_force, substructure_frfs


@pytest.mark.slow
def test_full_system_ground_force_matches_coupled_prediction_at_resonances(system_6dof):
    # lightly damped modes (ζ down to 0.6 %) need fine resolution: 256 s segments
    rec = full_system_test(
        system_6dof, fs=256.0, duration=1200.0, nperseg=2**16, rng=np.random.default_rng(3)
    )
    f = rec.frf.freq
    H = rec.frf.H[:, :, 0]  # ground force per stage displacement (N/m)
    Hm = coupled_ground_force(system_6dof, f)[:, :, 0]
    full, _, _ = assembled_system(system_6dof)
    fn, _ = full.natural_frequencies()
    # transmitted-force PSD = |H|² G_uu with the same drive PSD: compare |H| at every mode
    # in band, on the channel where the mode transmits most
    for fr in fn[fn < 20]:
        i = int(np.argmin(np.abs(f - fr)))
        k = int(np.argmax(np.abs(Hm[i])))
        assert abs(20 * np.log10(np.abs(H[i, k]) / np.abs(Hm[i, k]))) < 0.5, fr
    # and the measured PSD itself against |H_model|² G_uu away from the sharpest peaks
    G = np.real(np.diagonal(rec.psd.G, axis1=1, axis2=2))
    from rths.signals.spectral import csd_matrix

    Guu = np.real(csd_matrix(rec.stage[:, None], rec.fs, nperseg=2**16).G[:, 0, 0])
    band = (f > 0.5) & (f < 18)
    pred = np.abs(Hm[band, 0]) ** 2 * Guu[band]
    ratio_db = 10 * np.log10(G[band, 0] / pred)
    assert np.median(np.abs(ratio_db)) < 0.5


def test_blocked_force_matches_the_physical_substructure_model(system_6dof):
    rec = blocked_test(system_6dof, fs=256.0, duration=300.0, nperseg=2**14)
    f = rec.frf.freq
    model = substructure_frfs(system_6dof, f).Pi[:, :, 0]
    band = (f > 1.0) & (f < 15.0)
    # magnitudes: the exciter's causal second difference only adds phase (1.5 samples)
    for ch in (0, 2, 3, 5):  # S1x, S1z, S2x, S2z carry the x-excited load
        err = 20 * np.log10(np.abs(rec.frf.H[band, ch, 0]) / np.abs(model[band, ch]))
        assert np.median(np.abs(err)) < 0.2
        assert np.max(np.abs(err)) < 0.5
    lag = np.angle(rec.frf.H[band, 0, 0] / model[band, 0])
    assert np.median(np.abs(lag + 2 * np.pi * f[band] * 1.5 / rec.fs)) < 0.01


def test_dynamic_stiffness_from_table_test(system_6dof):
    lab = virtual_lab_from_config(
        {"converters": {"force": {"range": 5000.0, "bits": 24}}}, system_6dof
    ).open()
    ds = dynamic_stiffness_test(lab, duration=128.0, nperseg=4096, rng=np.random.default_rng(2))
    f = ds.freq
    band = (f > 2.0) & (f < 12.0)
    model = substructure_frfs(system_6dof, f[band]).P @ ds.T  # reaction per table pose
    for r, c in ((0, 0), (1, 1), (2, 2), (0, 4)):  # S1x/tx, S1y/ty, S1z/tz, S1x/θy
        err = 20 * np.log10(np.abs(ds.P6[band, r, c]) / np.abs(model[:, r, c]))
        assert np.median(np.abs(err)) < 0.5, (r, c)
    assert ds.P.shape[1:] == (12, 12)
