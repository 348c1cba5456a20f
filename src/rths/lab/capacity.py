"""What a test asks of the table against what the table can deliver: actuator velocity.

A servo-hydraulic actuator cannot move faster than its valve's flow at full opening allows
(:attr:`rths.transfer.hydraulic.ServoHydraulicActuator.no_load_velocity`, reported by a
backend's :meth:`~rths.lab.backend.Backend.velocity_capacity`). Beyond it the valve saturates:
the table lags its command by far more than any identification showed, an identification
at that level measures the saturation instead of the table, and the stability verdict —
poles of a *linear* loop — no longer describes the loop that runs (the generated systems of
``benchmarks/bench_adaptive.py`` that asked for it aborted within seconds of the ramp-up).

The demand is the RMS velocity of each actuator's desired motion for the test with perfect
tracking (:func:`velocity_demand`: the TPHS-predicted motion of
:func:`rths.transfer.iteration.bin_averaged_drive_psd`, ``σ_v² = ∫ (2πf)² G_d df`` up to four
times the exciter's cutoff). On finished runs of the virtual lab it is within 7 % of the
RMS velocity the LVDTs measured. The velocity of a random test is Gaussian, so the check
is the stroke's (:data:`rths.lab.preflight.PEAK_FACTOR`): ``PEAK_FACTOR σ_v`` must stay
within the capacity (a Gaussian exceeds 3σ on 0.27 % of its samples). Velocity is linear in
the drive, so the check also says how far the exciter's RMS must come down.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rths.errors import ConfigError
from rths.lab.preflight import PEAK_FACTOR
from rths.transfer.iteration import bin_averaged_drive_psd
from rths.units import INCH

if TYPE_CHECKING:
    from rths.lab.backend import Backend
    from rths.models.notional import NotionalSystem
    from rths.transfer.kinematics import TableGeometry

__all__ = ["VelocityCheck", "check_velocity", "require_velocity_capacity", "velocity_demand"]


def velocity_demand(
    system: NotionalSystem, geometry: TableGeometry, interface_height: float
) -> np.ndarray:
    """RMS velocity (m/s) of each actuator's desired motion for the test, ``(n_act,)``
    (module notes): perfect tracking of the TPHS-predicted motion at the exciter's RMS."""
    f = np.linspace(0.0, 4.0 * float(system.exciter.cutoff_hz), 1025)  # bins averaged
    g = bin_averaged_drive_psd(system, geometry, interface_height, f)
    w2 = (2.0 * np.pi * f[:, None]) ** 2
    return np.sqrt(np.sum(w2 * g, axis=0) * float(f[1] - f[0]))


@dataclass(frozen=True)
class VelocityCheck:
    """The test's velocity demand beside the table's capacity, per actuator.

    Attributes
    ----------
    actuators : tuple of str
    demand_rms : (n_act,) m/s
        :func:`velocity_demand`.
    capacity : (n_act,) m/s
        The backend's :meth:`~rths.lab.backend.Backend.velocity_capacity`.
    exciter_rms : float
        The exciter's RMS the demand was computed at (m).
    """

    actuators: tuple[str, ...]
    demand_rms: np.ndarray
    capacity: np.ndarray
    exciter_rms: float

    @property
    def usage(self) -> np.ndarray:
        """``PEAK_FACTOR σ_v`` over the capacity, per actuator (≤ 1 fits)."""
        return PEAK_FACTOR * self.demand_rms / self.capacity

    @property
    def fits(self) -> bool:
        """Whether every actuator's 3σ velocity is within its capacity."""
        return bool(np.all(self.usage <= 1.0))

    @property
    def largest_exciter_rms(self) -> float:
        """The exciter RMS (m) at which the most used actuator reaches its capacity."""
        return float(self.exciter_rms / np.max(self.usage))

    def message(self) -> str:
        """One line: the worst actuator, its demand and the capacity."""
        i = int(np.argmax(self.usage))
        return (
            f"the test asks {self.actuators[i]} for {self.demand_rms[i]:.3f} m/s RMS "
            f"({PEAK_FACTOR:g}σ {PEAK_FACTOR * self.demand_rms[i]:.3f} m/s), "
            f"{self.usage[i]:.2f}× the {self.capacity[i]:.3f} m/s its valve delivers at full "
            "opening: the valves would saturate"
        )

    def hint(self) -> str:
        """What to lower, and to what."""
        return (
            f"lower [equipment.exciter] rms from {self.exciter_rms / INCH:.3g} in to at most "
            f"{self.largest_exciter_rms / INCH:.3g} in (velocity is linear in the drive), or "
            "use a table with larger valves"
        )

    def summary(self) -> dict:
        """JSON-ready numbers."""
        return {
            "demand_rms_m_s": dict(zip(self.actuators, map(float, self.demand_rms), strict=True)),
            "capacity_m_s": dict(zip(self.actuators, map(float, self.capacity), strict=True)),
            "peak_factor": PEAK_FACTOR,
            "fits": self.fits,
            "largest_exciter_rms_m": self.largest_exciter_rms,
        }


def check_velocity(
    backend: Backend, system: NotionalSystem, geometry: TableGeometry, interface_height: float
) -> VelocityCheck | None:
    """The test's velocity demand against ``backend``'s capacity, or ``None`` when the
    backend states no capacity."""
    stated = getattr(backend, "velocity_capacity", None)  # a backend outside the contract
    cap = stated() if callable(stated) else None
    if not cap:
        return None
    names = tuple(geometry.names)
    demand = velocity_demand(system, geometry, interface_height)
    capacity = np.array([float(cap[n]) for n in names])
    return VelocityCheck(names, demand, capacity, float(system.exciter.rms))


def require_velocity_capacity(
    backend: Backend, system: NotionalSystem, geometry: TableGeometry, interface_height: float
) -> VelocityCheck | None:
    """:func:`check_velocity`, refusing a test the valves cannot follow.

    Raises
    ------
    ConfigError
        At ``equipment.exciter.rms``: the worst actuator, its demand, the capacity and the
        largest exciter RMS the table follows.
    """
    check = check_velocity(backend, system, geometry, interface_height)
    if check is not None and not check.fits:
        raise ConfigError(check.message(), where="equipment.exciter.rms", hint=check.hint())
    return check
