"""The virtual lab's backend class: channels, block and per-sample I/O (timing and
calibration notes in :mod:`rths.lab.virtual`)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from rths.errors import BackendError
from rths.jit import compiled_entry
from rths.lab import _kernel as K
from rths.lab.backend import Backend, BlockResult, Channel, CompiledPlant
from rths.lab.compiled import lab_arrays, lab_command, lab_exchange, restore_lab
from rths.lab.rig import Rig
from rths.lab.sensors import Converter
from rths.lab.virtual.analysis import energy_report, linearize, oil_column_modes
from rths.models.lti import StateSpace
from rths.units import INCH

__all__ = ["VirtualLab"]


class VirtualLab(Backend):
    """The simulated rig as a :class:`~rths.lab.backend.Backend`.

    Parameters
    ----------
    rig : Rig
        The assembled model (its state is the lab's state).
    fs : float
        Control rate (Hz).
    substeps : int
        RK4 sub-steps per control sample.
    io_delay : int
        Samples between writing a command and the D/A applying it.
    lvdt, force, command : Converter
        Converters of the LVDT and force channels and of the commands.
    rng : numpy.random.Generator
        Source of converter noise.
    stage_mass : float
        Exciter stage mass (kg); 0 without equipment.
    interface_height : float, optional
        Interface reference (sensor tops) above the platen origin (m); default the
        payload's sensor height, else 0.
    """

    name = "virtual"

    def __init__(
        self,
        rig: Rig,
        fs: float = 1024.0,
        substeps: int = 4,
        io_delay: int = 1,
        *,
        lvdt: Converter | None = None,
        force: Converter | None = None,
        command: Converter | None = None,
        rng: np.random.Generator | None = None,
        stage_mass: float = 0.0,
        interface_height: float | None = None,
    ):
        super().__init__()
        if not np.isfinite(fs) or fs <= 0:
            raise BackendError(f"sample rate must be positive, got {fs}", where="lab.fs")
        if int(substeps) < 1:
            raise BackendError("substeps must be at least 1", where="lab.substeps")
        if int(io_delay) < 0:
            raise BackendError("io_delay must be >= 0", where="lab.io_delay_samples")
        self.rig = rig
        self._fs = float(fs)
        self.substeps = int(substeps)
        self._io_delay = int(io_delay)
        g = rig.geometry
        self._geometry = g
        if interface_height is None:
            pts = rig.payload.isolators.points if rig.payload is not None else np.zeros((1, 3))
            interface_height = float(pts[:, 2].mean())
        self._interface_height = float(interface_height)
        self.lvdt = lvdt or Converter(4 * INCH, 16, 0.0)
        self.force = force or Converter(2224.0, 16, 0.0)
        self.command = command or Converter(4 * INCH, 16, 0.0)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.stage_mass = float(stage_mass)
        self.has_payload = rig.payload is not None
        cmd, lvdt, frc = self.command, self.lvdt, self.force
        ins = [
            Channel(n, "m", "command", float(s), cmd.lsb, cmd.noise)
            for n, s in zip(g.names, g.stroke, strict=True)
        ]
        if self.has_payload:
            ins.append(Channel("exciter", "m", "drive"))
        outs = [Channel(n, "m", "lvdt", lvdt.range, lvdt.lsb, lvdt.noise) for n in g.names]
        if self.has_payload:
            outs += [
                Channel(n, "N", "force", frc.range, frc.lsb, frc.noise)
                for n in rig.payload.isolators.direction_names("S")
            ]
        self._inputs = tuple(ins)
        self._outputs = tuple(outs)
        self.reset()

    # -- metadata -------------------------------------------------------------------------
    @property
    def inputs(self) -> tuple[Channel, ...]:
        return self._inputs

    @property
    def outputs(self) -> tuple[Channel, ...]:
        return self._outputs

    @property
    def fs(self) -> float:
        return self._fs

    @property
    def io_delay(self) -> int:
        return self._io_delay

    @property
    def geometry(self):
        return self._geometry

    @property
    def interface_height(self) -> float:
        return self._interface_height

    @property
    def payload(self) -> bool:
        return self.has_payload

    def compiled_plant(self) -> CompiledPlant:
        """The lab as the offline clock's compiled bundles (:mod:`rths.lab.compiled`); its
        state is shared, and ``finish(n)`` hands the pipeline back after ``n`` samples."""
        self._require_open()
        self._end_exchange()
        arr = lab_arrays(self)
        return CompiledPlant(
            arr.params, arr.state, arr.noise, self.rng, lambda n: restore_lab(self, arr, n)
        )

    @property
    def actuator_names(self) -> tuple[str, ...]:
        """Actuator (command and LVDT channel) names."""
        return self.geometry.names

    # -- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to rest: state, command pipeline and exciter history cleared."""
        self.rig.reset()
        self._pipeline = np.zeros((self.io_delay, self.geometry.n))
        self._stage_hist = np.zeros(2)
        self._last = None
        self._pending = None
        self._exchange = None
        self.time = 0.0

    def open(self) -> VirtualLab:
        self.reset()
        return super().open()

    def close(self) -> None:
        self._end_exchange()
        super().close()

    def end_exchange(self) -> None:
        """Hand the compiled exchange's pipeline back (``run_block`` continues from it)."""
        self._end_exchange()

    # -- I/O ------------------------------------------------------------------------------
    def step(self, inputs: np.ndarray) -> np.ndarray:
        """One sample (see the module's timing notes); returns the outputs read at its start."""
        a = np.asarray(inputs, dtype=float).reshape(1, -1)
        res = self.run_block(a)
        return res.outputs[0]

    def run_block(self, inputs: np.ndarray, *, energy: bool = False) -> BlockResult:
        """Advance ``len(inputs)`` samples in one compiled call.

        ``inputs`` is ``(n, n_in)`` in :attr:`inputs` order. The result's ``truth`` holds the
        noiseless LVDTs, sensor forces, platen pose and the commands as applied.
        """
        self._require_open()
        self._end_exchange()
        a = self.validate_inputs(inputs)
        if a.ndim == 1:
            a = a[None, :]
        n = a.shape[0]
        na = self.geometry.n
        dt = 1.0 / self._fs
        cmd = a[:, :na]
        stroke = self.geometry.stroke
        clamped = np.abs(cmd) > stroke
        cmd = np.clip(cmd, -stroke, stroke)
        cmd, _ = self.command.convert(cmd)
        applied = np.vstack([self._pipeline, cmd])
        self._pipeline = applied[n:].copy()
        applied = np.ascontiguousarray(applied[:n])
        if self.has_payload:
            u = np.concatenate([self._stage_hist, a[:, na]])
            acc = (u[2:] - 2 * u[1:-1] + u[:-2]) / dt**2
            self._stage_hist = u[-2:].copy()
            fexc = -self.stage_mass * acc
        else:
            fexc = np.zeros(n)
        out = self.rig.run(applied, fexc, dt, self.substeps, energy=energy)
        flags = out.flags.copy()
        flags[clamped.any(axis=1)] |= K.FLAG_CLAMPED
        y_l, _ = self.lvdt.convert(out.lvdt, self.rng)
        cols = [y_l]
        if self.has_payload:
            y_f, _ = self.force.convert(out.force, self.rng)
            cols.append(y_f)
        outputs = np.hstack(cols)
        names = self.geometry.names
        events = {
            "clamped": {nm: int(clamped[:, i].sum()) for i, nm in enumerate(names)},
            "valve_saturated": {nm: int(out.events[i, 0]) for i, nm in enumerate(names)},
            "velocity_limit": {nm: int(out.events[i, 1]) for i, nm in enumerate(names)},
            "stroke_exceeded": {nm: int(out.events[i, 2]) for i, nm in enumerate(names)},
        }
        if out.completed < n:
            events["nonfinite_at"] = int(out.completed)
            outputs[out.completed :] = np.nan
        self.time += n * dt
        truth = {
            "lvdt": out.lvdt,
            "force": out.force,
            "pose": out.pose,
            "applied": applied,
            "exciter_force": fexc,
        }
        self._last = outputs[-1].copy()
        return BlockResult(outputs, flags, events, truth)

    # -- closed-loop exchange ---------------------------------------------------------------
    def _begin_exchange(self):
        if self._exchange is None:
            arr = lab_arrays(self)
            lp, ls = arr.params, arr.state
            nl, nf = np.zeros(arr.n_act), np.zeros(arr.n_force)
            # the compiled calls, without numba's per-call type dispatch (per-sample use)
            exchange = compiled_entry(lab_exchange, lp, ls, 0.0, nl, nf)
            command = compiled_entry(lab_command, np.zeros(arr.n_act), lp, ls)
            self._exchange = {"arr": arr, "exchange": exchange, "command": command, "stage": 0.0}
        return self._exchange

    def _end_exchange(self) -> None:
        if self._exchange is not None:
            restore_lab(self, self._exchange["arr"], 0)
            self._exchange = None

    def read_sample(self) -> np.ndarray:
        """Outputs at this tick (LVDTs, then forces); the interval then advances with the
        command queued ``io_delay`` ticks ago (compiled, see :mod:`rths.lab.compiled`)."""
        self._require_open()
        w = self._begin_exchange()
        arr = w["arr"]
        nl = self.rng.standard_normal(arr.n_act) * arr.noise[0]
        nf = self.rng.standard_normal(arr.n_force) * arr.noise[1]
        ok = w["exchange"](arr.params, arr.state, w["stage"], nl, nf)
        self.time += arr.params.dt
        ls = arr.state
        out = np.concatenate([ls.lvdt, ls.force]) if self.has_payload else ls.lvdt.copy()
        if not ok:
            out[:] = np.nan
        self._last = out
        return out.copy()

    def write_sample(self, inputs: np.ndarray) -> None:
        """Queue the commands (clamped to the stroke, D/A-quantised); an exciter drive value
        is the stage displacement of the next tick."""
        self._require_open()
        a = self.validate_inputs(inputs)
        w = self._begin_exchange()
        arr = w["arr"]
        na = arr.n_act
        w["command"](np.ascontiguousarray(a[:na]), arr.params, arr.state)
        if self.has_payload:
            w["stage"] = float(a[na])

    def truth(self) -> dict:
        """Noiseless values of the last :meth:`read_sample` (platen pose, forces, LVDTs)."""
        if self._exchange is None:
            return {}
        out = self._exchange["arr"].state.out
        return {
            "pose": out.pose[0].copy(),
            "force": out.force[0].copy(),
            "lvdt": out.lvdt[0].copy(),
        }

    # -- analysis (rths.lab.virtual.analysis) ---------------------------------------------
    def linearize(self, forces: bool = False) -> StateSpace:
        """Small-signal model at rest (:func:`rths.lab.virtual.analysis.linearize`)."""
        return linearize(self, forces)

    def linear_model(
        self, *, forces: bool = False, amplitude: Mapping[str, float] | None = None
    ) -> StateSpace:
        """Small-signal model for the stability analysis (the backend contract): commands →
        LVDTs, then the sensor forces when ``forces``; at rest, or at the per-actuator RMS
        velocity ``amplitude`` (m/s) of a test (:func:`rths.lab.virtual.analysis.linearize`).
        """
        return linearize(self, forces, amplitude)

    def velocity_capacity(self) -> dict[str, float] | None:
        """Each servo-hydraulic actuator's no-load velocity (m/s,
        :attr:`rths.transfer.hydraulic.ServoHydraulicActuator.no_load_velocity`); ``None``
        for a table of linear actuators (no flow limit)."""
        acts = getattr(self.rig, "actuators", ()) or ()
        if self.rig.mode != "hydraulic" or len(acts) != self.geometry.n:
            return None
        names = self.geometry.names
        return {n: float(a.no_load_velocity) for n, a in zip(names, acts, strict=True)}

    def oil_column_modes(self) -> dict[str, float]:
        """Oil-column natural frequencies (Hz;
        :func:`rths.lab.virtual.analysis.oil_column_modes`)."""
        return oil_column_modes(self)

    def energy_report(self) -> dict[str, float]:
        """Energy accumulators and stored energies (J;
        :func:`rths.lab.virtual.analysis.energy_report`)."""
        return energy_report(self)
