"""The gate refuses a test whose velocity the valves cannot deliver, whatever the poles of
the linear loop say (the generated systems that asked for it passed and aborted within
seconds), and says how far the drive must come down."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from rths.io.config import load_config
from rths.lab.capacity import check_velocity
from rths.lab.preflight import PEAK_FACTOR
from rths.rtloop.gate import stability_gate
from rths.rtloop.session import RTHSSession
from rths.transfer.compensation import Compensator
from rths.units import INCH

DEMO_COMPENSATOR = Path(__file__).parent / "data" / "compensator_6dof_payload_on.json"


def test_the_gate_refuses_a_drive_the_valves_cannot_follow(example_paths):
    s = RTHSSession(load_config(example_paths["6dof"]),
                    compensator=Compensator.load(DEMO_COMPENSATOR))  # fmt: skip
    lab = s.backend
    nominal = s.gate()
    assert nominal.passed and nominal.saturation is None
    # the same loop with the exciter at 0.3 in: 1.5× the velocity (linear in the drive)
    hot = dataclasses.replace(s.system, exciter=dataclasses.replace(s.system.exciter,
                                                                    rms=0.3 * INCH))  # fmt: skip
    gate = stability_gate(s.setup, backend=lab, system=hot, compensator=s.compensator)
    # the poles are the same (the linearisation moves, the loop is stable) ...
    assert gate.verdict is not None and gate.label == "stable"
    # ... but the test saturates the vertical valves: refused, and the reason says so
    assert not gate.passed and gate.summary()["saturation"] == gate.saturation
    check = check_velocity(lab, hot, lab.geometry, lab.interface_height)
    worst = int(np.argmax(check.usage))
    assert check.usage[worst] == pytest.approx(
        PEAK_FACTOR * check.demand_rms[worst] / lab.velocity_capacity()[lab.geometry.names[worst]]
    )
    assert check.usage[worst] > 1.2
    reason = gate.reason()
    assert reason.startswith("the stability verdict (a linear loop) does not hold")
    assert f"{check.capacity[worst]:.3f} m/s its valve delivers" in reason
    assert f"to at most {check.largest_exciter_rms / INCH:.3g} in" in reason
    # compensating the table does not help a valve that cannot deliver: the hint says only --force
    assert gate.hint() == "--force to override" and "compensate" not in gate.hint()
    # a backend that states no capacity is judged on its poles alone, as before
    lab_blind = type("Blind", (), {})()
    for k in ("io_delay", "linear_model", "geometry", "interface_height"):
        setattr(lab_blind, k, getattr(lab, k))
    blind = stability_gate(s.setup, backend=lab_blind, system=hot, compensator=s.compensator)
    assert blind.saturation is None and blind.passed
    assert blind.hint("--force to export it") == "compensate the table, or --force to export it"
