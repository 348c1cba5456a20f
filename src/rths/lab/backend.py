"""The contract between rths and a rig: channels, timing, table, exchange, abort.

A backend is a rig as everything above the lab layer sees it — the loop, the pre-run gate,
identification and compensation know nothing else about it:

- **channels** with names, SI units, kinds and ranges: :attr:`Backend.inputs` (what we
  write: actuator displacement commands, then drives such as the exciter) and
  :attr:`Backend.outputs` (what we read: LVDTs, force sensors) — :class:`Channel`;
- **timing**: :attr:`Backend.fs` (Hz) and :attr:`Backend.io_delay` (samples between computing
  a command and the table receiving it);
- **the table**: :attr:`Backend.geometry` (:class:`~rths.transfer.kinematics.TableGeometry`:
  actuator names, pins, bases, strokes, driven DOFs), :attr:`Backend.interface_height` (m,
  the interface reference above the platen origin) and :attr:`Backend.payload`;
- **optional models and values**: :meth:`Backend.linear_model` (small-signal model, ``None``
  by default), :meth:`Backend.truth` (noiseless values for records, ``{}`` by default);
- **capabilities**: :meth:`Backend.compiled_plant` (a rig the offline clock can inline in
  compiled code, ``None`` by default: the rig runs on the paced clock),
  :attr:`Backend.paces_exchange` with :meth:`Backend.tick_time_ns` (the rig keeps its own
  sample clock and the paced clock follows it), :meth:`Backend.link_stats`;
- **life cycle** ``open() → (step | run_block | read_sample/write_sample)* → close()``
  (also a context manager), with :meth:`Backend.abort` after a fault (the rig brings itself
  to neutral; never raises), :meth:`Backend.end_exchange` when a closed loop stops normally,
  and :meth:`Backend.ramp_to_neutral`.

Time advances one control sample per ``step`` (or per row of ``run_block``, or per
``read_sample``/``write_sample`` pair). In the closed-loop exchange the command written
after reading sample ``k`` acts over ``[t_{k+d}, t_{k+d+1})`` with ``d = io_delay``; a drive
value written then acts from sample ``k + 1``. Every backend passes the same conformance
tests (``tests/lab/test_backend_conformance.py``).

Registry
--------
Backends are selected by name with :func:`get_backend`. A name resolves, in this order, to
a factory given to :func:`register_backend` in this process, a built-in backend
(:data:`BUILTIN_BACKENDS`, ``"module:factory"`` references imported on first use, so this
module depends on none of them), or an installed package's entry point in the group
:data:`ENTRY_POINT_GROUP` (``rths.backends``), e.g. in its ``pyproject.toml``::

    [project.entry-points."rths.backends"]
    mylab = "mylab.rths_backend:make_backend"

A factory is called with keywords — ``config`` (the validated ``[lab]`` section,
:mod:`rths.io.config_lab`), ``system`` (the test's notional system, for a rig that carries
the equipment) and ``payload`` (``None`` for the config's choice) — and returns an
unopened :class:`Backend`; it should accept and ignore keywords it does not use.

This is deliberately close to Sandia Rattlesnake's acquisition/output split and to
OpenFresco's split of an experimental *control* (this contract) from the *setup* (the
test's kinematics, built by :mod:`rths.rtloop.setup`), without frame queues: one sample or
one block at a time, arrays in and out.
"""

from __future__ import annotations

import abc
import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any

import numpy as np

from rths.errors import BackendError
from rths.transfer.kinematics import TableGeometry

__all__ = [
    "BUILTIN_BACKENDS",
    "CHANNEL_KINDS",
    "ENTRY_POINT_GROUP",
    "Backend",
    "BlockResult",
    "Channel",
    "CompiledPlant",
    "available_backends",
    "get_backend",
    "register_backend",
]

#: What a channel can be: written (``command``, ``drive``) or read (``lvdt``, ``force``).
CHANNEL_KINDS = ("command", "drive", "lvdt", "force")


@dataclass(frozen=True)
class Channel:
    """One input or output channel.

    Parameters
    ----------
    name : str
        Unique channel name, e.g. ``"X1"``, ``"S1x"``, ``"exciter"``.
    unit : str
        SI unit, e.g. ``"m"``, ``"N"``.
    kind : str
        ``"command"``, ``"drive"``, ``"lvdt"`` or ``"force"`` (:data:`CHANNEL_KINDS`).
    limit : float
        Magnitude limit in ``unit`` (stroke for commands, converter range for sensors);
        ``inf`` when there is none.
    resolution : float
        Converter step (LSB) in ``unit``; 0 when unknown or not quantised.
    noise : float
        White noise floor of the converter, RMS in ``unit``; 0 when unknown.
    """

    name: str
    unit: str
    kind: str
    limit: float = float("inf")
    resolution: float = 0.0
    noise: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping (an infinite limit is ``None``)."""
        return {
            "name": self.name,
            "unit": self.unit,
            "kind": self.kind,
            "limit": self.limit if math.isfinite(self.limit) else None,
            "resolution": self.resolution,
            "noise": self.noise,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "channel") -> Channel:
        """The channel of :meth:`to_dict`; anything malformed is a :class:`BackendError`."""
        try:
            name, unit, kind = str(d["name"]), str(d["unit"]), str(d["kind"])
            limit = float("inf") if d.get("limit") is None else float(d["limit"])
            resolution, noise = float(d.get("resolution", 0.0)), float(d.get("noise", 0.0))
        except (KeyError, TypeError, ValueError) as exc:
            raise BackendError(f"malformed channel {d!r} ({exc})", where=where) from None
        if kind not in CHANNEL_KINDS:
            raise BackendError(
                f"channel {name!r} has kind {kind!r}, not one of {', '.join(CHANNEL_KINDS)}",
                where=where,
            )
        if not name or not (limit > 0) or not (resolution >= 0) or not (noise >= 0):
            raise BackendError(
                f"channel {name!r}: needs a name, a positive limit and a resolution and noise ≥ 0",
                where=where,
            )
        if not (math.isfinite(resolution) and math.isfinite(noise)):
            raise BackendError(f"channel {name!r}: non-finite resolution or noise", where=where)
        return cls(name, unit, kind, limit, resolution, noise)


@dataclass(frozen=True, eq=False)
class CompiledPlant:
    """A rig the offline clock runs inside its compiled loop (:meth:`Backend.compiled_plant`).

    The bundles are those of :mod:`rths.lab.compiled` (``LabParams``, ``LabState``): the
    offline block advances them with ``lab_exchange``/``lab_command``, sample for sample as
    the per-sample exchange would.

    Attributes
    ----------
    params, state : the compiled exchange's read-only parameters and its state (advanced
        in place)
    noise : (2,) converter noise RMS ``[lvdt (m), force (N)]``, drawn by the clock
    rng : numpy.random.Generator the clock draws that noise from
    finish : ``finish(n_samples)`` hands the state back to the backend after the run
    """

    params: Any
    state: Any
    noise: np.ndarray
    rng: np.random.Generator
    finish: Callable[[int], None]


@dataclass
class BlockResult:
    """The samples of one block.

    Attributes
    ----------
    outputs : (n, n_out) ndarray
        Output channel samples, columns in :attr:`Backend.outputs` order.
    flags : (n,) int ndarray
        Per-sample event bit mask (``FLAG_*`` of :mod:`rths.lab._kernel`: command clamped,
        valve saturated, velocity limit, stroke exceeded, non-finite state).
    events : dict
        Event counts by kind and channel, e.g. ``{"clamped": {"X1": 3}, ...}``.
    truth : dict
        Backend-specific noiseless quantities (for the virtual lab: ``"lvdt"``, ``"force"``,
        ``"pose"``, ``"ground"``), useful for checks; real hardware returns ``{}``.
    """

    outputs: np.ndarray
    flags: np.ndarray
    events: dict = field(default_factory=dict)
    truth: dict = field(default_factory=dict)

    def channel(self, backend: Backend, name: str) -> np.ndarray:
        """The column of output channel ``name``."""
        return self.outputs[:, backend.output_index(name)]


class Backend(abc.ABC):
    """A rig as the loop, the gate, identification and compensation see it (module notes).

    Subclasses implement the channel table (:attr:`inputs`, :attr:`outputs`), :attr:`fs`,
    :attr:`io_delay`, :attr:`geometry`, :attr:`interface_height` and :meth:`step`; a rig
    that can run a closed loop also implements :meth:`read_sample`/:meth:`write_sample`.
    Everything else has a default that is right for a rig that offers nothing more.
    """

    #: Registry name of the implementation.
    name: str = "abstract"

    def __init__(self) -> None:
        self._open = False
        self._aborted: str | None = None

    # -- metadata -------------------------------------------------------------------------
    @property
    @abc.abstractmethod
    def inputs(self) -> tuple[Channel, ...]:
        """Channels written each sample (commands first, then drives)."""

    @property
    @abc.abstractmethod
    def outputs(self) -> tuple[Channel, ...]:
        """Channels read each sample."""

    @property
    @abc.abstractmethod
    def fs(self) -> float:
        """Control/sample rate (Hz)."""

    @property
    @abc.abstractmethod
    def io_delay(self) -> int:
        """Samples between computing a command and the table receiving it: the command
        written at tick ``k`` acts over ``[t_{k+d}, t_{k+d+1})``."""

    @property
    @abc.abstractmethod
    def geometry(self) -> TableGeometry:
        """The table layout: actuator names (the command channels, in order), pins, bases,
        strokes and driven DOFs."""

    @property
    @abc.abstractmethod
    def interface_height(self) -> float:
        """Height of the interface reference (the force sensors' tops) above the platen
        origin (m)."""

    @property
    def payload(self) -> bool:
        """Whether the equipment is aboard (the rig has force channels)."""
        return any(c.kind == "force" for c in self.outputs)

    def linear_model(self, *, forces: bool = False, amplitude=None):
        """A continuous :class:`~rths.models.lti.StateSpace` of the rig, or ``None``.

        Inputs: the actuator commands (m); outputs: the LVDTs (m), then the sensor forces
        ``S1x …`` (N) when ``forces``. At rest, or linearised at the per-actuator RMS
        velocity ``amplitude`` ``{name: m/s}`` of the test. ``None`` (the default) means the
        rig has no model: the stability analysis then uses the compensator's fitted models.
        """
        return None

    def velocity_capacity(self) -> dict[str, float] | None:
        """The largest piston speed of each actuator ``{name: m/s}`` (a servo valve's flow
        at full opening and no load over the piston area), or ``None`` (the default: not
        known). What a test may ask of the table is checked against it
        (:mod:`rths.lab.capacity`)."""
        return None

    def truth(self) -> dict[str, np.ndarray]:
        """Noiseless values of the last :meth:`read_sample`, for records (e.g. the platen
        ``"pose"`` (6,), m and rad); ``{}`` when the rig has none (real hardware)."""
        return {}

    def compiled_plant(self) -> CompiledPlant | None:
        """The rig as compiled code the offline clock runs inside its own compiled loop, or
        ``None`` (the default: the rig runs on the paced clock only)."""
        return None

    @property
    def paces_exchange(self) -> bool:
        """Whether :meth:`read_sample` waits for the rig's own sample clock (a controller
        on its own clock): the paced clock then follows the rig instead of keeping its own
        schedule, and takes each step's lateness from :meth:`tick_time_ns`."""
        return False

    def tick_time_ns(self) -> int | None:
        """When the rig sampled the last :meth:`read_sample`, on this process's
        ``time.perf_counter_ns`` clock; ``None`` for a rig without its own clock."""
        return None

    def link_stats(self) -> dict:
        """Counters of the link to the rig (lost, duplicate, late, out-of-order packets,
        the controller's own counts), recorded with a run; ``{}`` when there is no link."""
        return {}

    def input_index(self, name: str) -> int:
        """Column of input channel ``name``; :class:`BackendError` if there is none."""
        return _index(self.inputs, name, "input")

    def output_index(self, name: str) -> int:
        """Column of output channel ``name``; :class:`BackendError` if there is none."""
        return _index(self.outputs, name, "output")

    # -- life cycle -----------------------------------------------------------------------
    def open(self) -> Backend:
        """Connect / initialise (the rig at rest, neutral); returns ``self``. Opening again
        after :meth:`abort` or :meth:`close` starts afresh."""
        self._open = True
        self._aborted = None
        return self

    def close(self) -> None:
        """Bring the rig to rest and disconnect. Safe to call twice, and after a fault."""
        self._open = False

    def abort(self, reason: str = "") -> None:
        """The host gives up the exchange after a fault: the rig must reach neutral without
        it (a controller ramps its actuators down on its own). Never raises; until the next
        :meth:`open` every exchange raises :class:`BackendError`. The default only refuses
        further exchanges (a simulated rig has nothing to bring down)."""
        self._aborted = reason or "aborted"

    @property
    def is_open(self) -> bool:
        """Whether :meth:`open` has been called (and not :meth:`close`)."""
        return self._open

    @property
    def aborted(self) -> str | None:
        """The reason given to :meth:`abort` since the last :meth:`open`, or ``None``."""
        return self._aborted

    def __enter__(self) -> Backend:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def _require_open(self) -> None:
        if not self._open:
            raise BackendError("backend is not open", where=self.name, hint="call open() first")
        if self._aborted is not None:
            raise BackendError(
                f"the exchange was aborted ({self._aborted})",
                where=self.name,
                hint="open() the backend again",
            )

    # -- I/O ------------------------------------------------------------------------------
    def validate_inputs(self, values: np.ndarray) -> np.ndarray:
        """Check a sample ``(n_in,)`` or block ``(n, n_in)`` of inputs: shape and finiteness."""
        a = np.asarray(values, dtype=float)
        n_in = len(self.inputs)
        if a.shape[-1:] != (n_in,) or a.ndim not in (1, 2):
            raise BackendError(
                f"expected {n_in} input values per sample "
                f"({', '.join(c.name for c in self.inputs)}), got shape {a.shape}",
                where=self.name,
            )
        if not np.all(np.isfinite(a)):
            bad = sorted({self.inputs[j].name for j in np.argwhere(~np.isfinite(a))[:, -1]})
            raise BackendError(f"non-finite input values on {bad}", where=self.name)
        return a

    @abc.abstractmethod
    def step(self, inputs: np.ndarray) -> np.ndarray:
        """Write one sample of inputs, advance one sample, return the outputs read at its
        start (``(n_out,)``)."""

    def run_block(self, inputs: np.ndarray) -> BlockResult:
        """Advance ``len(inputs)`` samples; the default loops over :meth:`step`."""
        a = self.validate_inputs(inputs)
        if a.ndim == 1:
            a = a[None, :]
        out = np.empty((a.shape[0], len(self.outputs)))
        for k in range(a.shape[0]):
            out[k] = self.step(a[k])
        return BlockResult(out, np.zeros(a.shape[0], np.int64))

    def write(self, inputs: np.ndarray) -> None:
        """Set the inputs of the next sample (used with :meth:`read` and :meth:`tick`)."""
        self._pending = self.validate_inputs(inputs)

    def tick(self) -> np.ndarray:
        """Advance one sample with the inputs last given to :meth:`write` (zeros if none)."""
        pending = getattr(self, "_pending", None)
        if pending is None:
            pending = np.zeros(len(self.inputs))
        self._last = self.step(pending)
        return self._last

    def read(self) -> np.ndarray:
        """The most recent output sample (zeros before the first)."""
        last = getattr(self, "_last", None)
        return np.zeros(len(self.outputs)) if last is None else last.copy()

    def ramp_to_neutral(self, start: np.ndarray, duration_s: float = 1.0) -> BlockResult:
        """Bring the inputs from ``start`` (the sample last written, ``(n_in,)``) to zero
        along a half cosine over ``duration_s`` through :meth:`run_block`; the last row
        written is exactly zero. Returns the block's samples."""
        a = self.validate_inputs(start)
        if a.ndim != 1:
            raise BackendError("start must be one sample of inputs", where=self.name)
        if not (np.isfinite(duration_s) and duration_s > 0):
            raise BackendError(f"ramp duration must be positive, got {duration_s}", where=self.name)
        n = max(1, round(duration_s * self.fs))
        shape = 0.5 * (1.0 + np.cos(np.pi * np.arange(1, n + 1) / n))
        return self.run_block(shape[:, None] * a[None, :])

    # -- closed-loop exchange (what a real-time loop uses) ---------------------------------
    def read_sample(self) -> np.ndarray:
        """Wait for the next sample tick and return the outputs sampled at it ``(n_out,)``.

        Together with :meth:`write_sample` this is the closed-loop protocol: per tick, read
        the sensors, compute, write the commands. Hardware backends implement both; the
        default raises :class:`BackendError`.
        """
        raise BackendError("this backend has no closed-loop exchange", where=self.name)

    def write_sample(self, inputs: np.ndarray) -> None:
        """Write the commands computed from the last :meth:`read_sample` ``(n_in,)``.

        Commands take effect after the backend's I/O delay; a drive channel (e.g. the
        exciter) written here takes effect from the next tick.
        """
        raise BackendError("this backend has no closed-loop exchange", where=self.name)

    def end_exchange(self) -> None:
        """The closed-loop exchange is over (the loop stopped normally; the last command
        written stays): a controller goes back to holding. Default: nothing to do."""
        return None


def _index(channels: tuple[Channel, ...], name: str, kind: str) -> int:
    for i, c in enumerate(channels):
        if c.name == name:
            return i
    raise BackendError(
        f"no {kind} channel {name!r}", hint=f"have {', '.join(c.name for c in channels)}"
    )


#: built-in backends: name → ``"module:factory"`` (imported when first asked for)
BUILTIN_BACKENDS: dict[str, str] = {
    "virtual": "rths.lab.virtual.build:backend_factory",
    "udp": "rths.lab.udp.host:backend_factory",
}
#: entry-point group installed packages declare their backends in
ENTRY_POINT_GROUP = "rths.backends"

_REGISTRY: dict[str, Callable[..., Backend]] = {}


def register_backend(name: str, factory: Callable[..., Backend]) -> None:
    """Make ``factory(**options)`` available as ``get_backend(name, **options)`` in this
    process (it takes precedence over a built-in or installed backend of that name)."""
    _REGISTRY[name] = factory


def _installed() -> dict:
    """Entry points of the :data:`ENTRY_POINT_GROUP` group, by name."""
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def available_backends() -> list[str]:
    """Names of the backends :func:`get_backend` knows (nothing is imported)."""
    return sorted(set(_REGISTRY) | set(BUILTIN_BACKENDS) | set(_installed()))


def _resolve(name: str) -> Callable[..., Backend]:
    if name in _REGISTRY:
        return _REGISTRY[name]
    if name in BUILTIN_BACKENDS:
        module, _, attr = BUILTIN_BACKENDS[name].partition(":")
        return getattr(importlib.import_module(module), attr)
    installed = _installed()
    if name not in installed:
        raise BackendError(
            f"unknown backend {name!r}",
            where="lab.backend",
            hint=f"known backends: {', '.join(available_backends())}",
        )
    ep = installed[name]
    try:
        factory = ep.load()
    except Exception as exc:  # a broken third-party package: say which and why
        raise BackendError(
            f"backend {name!r} from entry point {ep.value!r} cannot be loaded: "
            f"{type(exc).__name__}: {exc}",
            where="lab.backend",
        ) from None
    if not callable(factory):
        raise BackendError(
            f"entry point {ep.value!r} of backend {name!r} is not callable", where="lab.backend"
        )
    return factory


def get_backend(name: str, **options) -> Backend:
    """Create the backend registered as ``name`` (module notes: the registry).

    Raises
    ------
    BackendError
        If no backend has that name (the message lists the known ones), or an installed
        backend cannot be loaded.
    """
    return _resolve(name)(**options)
