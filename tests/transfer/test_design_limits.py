"""The high-frequency policy where no compensator is to blame: an actuator the test moves
less than the LVDT's noise, and a test whose own motion reaches past the band edge."""

from __future__ import annotations

import numpy as np
import pytest

from rths.errors import StabilityError
from rths.io.config import CompensationConfig
from rths.transfer.above_band import NoiseFloors, above_band_ratio
from rths.transfer.design import DesignOptions, DesignSpectrum, design_from_plants

FS = 1024.0
F = np.arange(0, 2049) * 0.25  # 0 … 512 Hz
BAND = (0.5, 20.0)
LVDT_RMS = 5e-6  # m over 0 … fs/2


def plant_response(f, delay=0.004):
    s = 2j * np.pi * f
    a, wn, z = 2 * np.pi * 12.0, 2 * np.pi * 50.0, 0.6
    return a / (s + a) * wn**2 / (s**2 + 2 * z * wn * s + wn**2) * np.exp(-s * delay)


def _design(desired: np.ndarray, names: tuple[str, ...]):
    A = np.repeat(plant_response(F)[:, None], len(names), axis=1)
    spec = DesignSpectrum(F, desired, NoiseFloors(2 * LVDT_RMS**2 / FS))
    opt = DesignOptions.from_settings(CompensationConfig(), BAND)
    return design_from_plants(F, A, np.ones(A.shape), names, FS, spec, opt)


def _white(rms: float) -> np.ndarray:
    sel = (F >= BAND[0]) & (F <= BAND[1])
    return np.where(sel, rms**2 / (sel.sum() * 0.25), 0.0)


def test_an_actuator_moved_less_than_the_lvdt_noise_is_not_judged():
    # Y1 moves 4 µm RMS (1.3 % of X1, so "driven" by share) beside a 5 µm LVDT floor
    desired = np.column_stack([_white(3e-4), _white(4e-6)])
    # oracle: with the floor alone above the band and perfect tracking in it, Y1's measured
    # displacement ratio is far over the 10 % limit: no compensator could meet it
    above = (F > BAND[1]).sum() * 2 * LVDT_RMS**2 / FS
    inside = desired[:, 1].sum() + ((F > 0) & (F <= BAND[1])).sum() * 2 * LVDT_RMS**2 / FS
    assert np.sqrt(above / inside) > 1.0
    d = _design(desired, ("X1", "Y1"))
    y1, x1 = d.choices["Y1"], d.choices["X1"]
    assert not y1.judged and y1.at_lvdt_floor and y1.chosen.lvdt_ratio > 1.0
    assert x1.judged and not x1.at_lvdt_floor and x1.chosen.admitted
    assert d.summary()["actuators"]["Y1"]["at_lvdt_floor"] is True
    # just above the floor it is judged again, and then no design meets the policy
    with pytest.raises(StabilityError, match=r"^Y1: no design meets|displacement RMS") as info:
        _design(np.column_stack([_white(3e-4), _white(6e-6)]), ("X1", "Y1"))
    assert info.value.where == "Y1"


def test_a_refusal_from_the_tests_own_motion_names_the_band_that_holds_it():
    # the test moves the table at a coupled mode just above the 20 Hz edge (20.5–21.5 Hz)
    g = _white(1e-3)
    bump = (F >= 20.5) & (F <= 21.5)
    g = g + np.where(bump, (0.09 * 1e-3) ** 2 / (bump.sum() * 0.25), 0.0)
    own = above_band_ratio(F, g, BAND[1])
    assert 0.085 < own < 0.095  # below the 10 % limit: not the "widen the band" case before
    # oracle of the band edge: above 21.5 Hz the desired motion has nothing left, above 21 Hz
    # it still has more than 1 % (a tenth of the limit)
    assert above_band_ratio(F, g, 21.5) == 0.0 and above_band_ratio(F, g, 21.0) > 0.01
    with pytest.raises(StabilityError, match="above-band command RMS") as info:
        _design(g[:, None], ("Z1",))
    hint = info.value.hint
    assert f"has {100 * own:.1f} % of its in-band RMS above 20 Hz" in hint
    assert "widen the band ([test] band_hz, --band) to 22 Hz" in hint
    # and with the band widened to it, the design is admitted
    A = plant_response(F)[:, None]
    spec = DesignSpectrum(F, g[:, None], NoiseFloors(2 * LVDT_RMS**2 / FS))
    opt = DesignOptions.from_settings(CompensationConfig(), (0.5, 22.0))
    d = design_from_plants(F, A, np.ones(A.shape), ("Z1",), FS, spec, opt)
    assert d.choices["Z1"].chosen.admitted
