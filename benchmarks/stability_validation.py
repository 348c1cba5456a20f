"""The stability verdict against runs: loop variants on the virtual lab, predicted and measured.

Used by ``benchmarks/bench_stability_validation.py`` (all variants, the table and the
confusion matrix) and by ``tests/rtloop/test_stability_validation.py`` (a slow subset).

Per variant (:class:`Variant`: 6-DOF or uniaxial table, uncompensated or compensated — the
compensator identified with the payload on, or on the bare table — feedback gain, added pure
delay in the command path):

1. **Prediction**: the pre-run gate's verdict (:meth:`rths.rtloop.session.RTHSSession.gate`),
   its growth rate and band at the test amplitude and at rest.
2. **Excited run**: the test as ``rths run --force`` would run it, 60 s of excitation or
   until the in-loop detector aborts. *Steady* when it finishes and the RMS of the desired
   motion neither grows nor shrinks over its second half (``|slope of ln RMS| <``
   :data:`STEADY_PER_S`).
3. **Free response**, the growth rate measured where the stationary run cannot show it.
   A loop predicted to grow at the test amplitude is measured while its growing motion
   passes the test's level: RMS actuator velocity (from the LVDTs) from ``WINDOW[0]`` to
   ``WINDOW[1]`` times the test's predicted one, below :data:`FLOW_LIMIT_FRACTION` of the
   valve's flow limit (:func:`flow_limit_velocity`: there the oscillation saturates and
   stops growing), over at least :data:`MIN_PERIODS` periods and 1 s. A loop that grows
   faster at rest than at the test amplitude starts **quiet** (no excitation; converter
   noise seeds its critical mode, which grows alone through the test's level); any other
   growing loop is **kicked** (excited for :data:`KICK_S` — the longer kick where the
   shorter leaves it below the test's level — then free from the test's level); where the
   first start shows no mode (a loop that aborts during the kick) the other is used. A loop
   predicted stable is excited for :data:`EXCITED_S` and then rings down with the exciter
   switched off, measured over the next 30 s at its own, decaying amplitude. In the window
   the modes of the desired motion of every actuator are found by the multi-channel matrix
   pencil (:func:`rths.analysis.free_response.stable_modes`, model orders from high to
   low); the measured growth is the least-damped confirmed mode's (it dominates the
   envelope; for a growing motion one with at least :data:`MIN_SHARE` of the window's
   energy, its halves not required to agree), cross-checked by the causal envelope at its
   frequency. After a ring-down a limit cycle is looked for (band envelope steady:
   coefficient of variation below 0.1 over the last 20 s).

**The comparison rule.** The valve and the friction are nonlinear, so the growth rate of an
oscillation depends on its amplitude (the compensated 6-DOF loops with 8 ms added delay grow
+2.9 … +6.0/s at rest and +0.3 … +1.9/s at the test's amplitude): such a loop has no single
growth rate (:func:`growth_along_amplitude`: as the quiet start of the one with K = 0 grows
from 0.1 to 1 times the test's level, its measured growth falls from +1.05 to +0.35/s, the
gate's at each window's amplitude from +1.18 to +0.35/s). The measured growth is therefore
compared with the gate's loop linearised at the RMS velocities measured in the window
(:func:`predicted_at`; the same mode: nearest frequency), for growing and decaying windows
alike, and a marginal loop's measured growth with that operating point's band. The window
is kept near the test's level (the deciding operating point; a loop that aborts before
reaching it is measured just before the abort, column ``v/v_test``), so this is the
verdict's own prediction evaluated where it was measured.

The harness (not the product) switches the exciter off: :class:`FreeResponseSession`.
Targets (issue 13 item 3): every loop predicted stable runs steady; every loop predicted
unstable diverges with a growing mode; a marginal verdict only where the band straddles zero;
the measured growth of a diverging loop within 25 % of the prediction (comparison rule).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rths.analysis.free_response import envelope_growth, stable_modes
from rths.errors import RthsError
from rths.io.config import config_from_dict
from rths.io.records import read_run
from rths.rtloop.session import RTHSSession
from rths.transfer.compensation import Compensator

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
#: compensators of the notional examples, identified with the payload aboard and on the bare
#: table (made by ``bench_stability_validation.py --make-compensators``)
COMPENSATORS = ROOT / "tests" / "rtloop" / "data"

DURATION_S = 60.0  # the excited run
EXCITED_S = 20.0  # excitation before a ring-down
FREE_S = 60.0  # length of a free-response run
WINDOW = (0.5, 2.0)  # a growing loop is measured while its RMS velocity is this × the test's
MIN_PERIODS = 5.0  # … over at least this many periods of the predicted mode (and 1 s)
#: … and below this fraction of the valve's flow limit (the RMS velocity of a sine whose peak
#: is the actuator's no-load velocity): a growing oscillation saturates there
FLOW_LIMIT_FRACTION = 0.8
#: a growing motion's mode carries at least this share of its window's energy
MIN_SHARE = 0.2
#: excitation before a free response from the test's amplitude (s); the longer one where the
#: shorter leaves the loop below ``WINDOW[0]`` of the test's level
KICK_S = (0.5, 2.0)
STEADY_PER_S = 0.01  # |d ln RMS / dt| of a steady excited run
TOLERANCE = 0.25  # measured growth of a diverging loop within 25 % of the prediction


@dataclass(frozen=True)
class Variant:
    """One loop: table, compensation, feedback gain, added delay (ms)."""

    case: str  # "6dof" or "uniaxial"
    compensation: str  # "none", "payload on" or "payload off"
    feedback_gain: float
    added_delay_ms: float = 0.0

    @property
    def name(self) -> str:
        comp = {"none": "uncomp", "payload on": "comp", "payload off": "comp-bare"}
        return (
            f"{self.case} {comp[self.compensation]} K={self.feedback_gain:g} "
            f"+{self.added_delay_ms:g}ms"
        )


def _variants() -> list[Variant]:
    out = []
    for K in (0.0, 0.3, 1.0):
        for delay in (0.0, 4.0, 8.0):
            out.append(Variant("6dof", "payload on", K, delay))
    out += [Variant("6dof", "payload off", 0.3, d) for d in (0.0, 4.0, 8.0)]
    out += [Variant("6dof", "none", K) for K in (0.0, 0.3, 1.0)]
    out += [Variant("6dof", "none", 0.0, 8.0)]
    for K in (0.0, 0.3, 1.0):
        for delay in (0.0, 8.0):
            out.append(Variant("uniaxial", "payload on", K, delay))
    out += [Variant("uniaxial", "payload off", 0.3, d) for d in (0.0, 4.0)]
    out += [Variant("uniaxial", "none", K) for K in (0.0, 0.3, 1.0)]
    out += [Variant("6dof", "payload on", 0.3, 2.0), Variant("uniaxial", "payload on", 0.3, 4.0)]
    return out


#: the full validation set (29 loops; 24 without the bare-table compensators)
VARIANTS: list[Variant] = _variants()
#: the subset CI runs as a slow test: stable, marginal and unstable loops of both tables,
#: among them an amplitude-dependent one (grows +3.6/s at rest, +0.7/s at the test's level)
SUBSET: list[Variant] = [
    Variant("6dof", "payload on", 0.3, 0.0),  # the demo's loop
    Variant("6dof", "none", 0.0),  # the uncompensated table
    Variant("6dof", "payload on", 1.0, 4.0),
    Variant("6dof", "payload on", 0.3, 8.0),  # amplitude-dependent growth
    Variant("6dof", "payload off", 0.3, 0.0),
    Variant("6dof", "none", 1.0),
    Variant("uniaxial", "payload on", 0.3, 0.0),
    Variant("uniaxial", "payload on", 0.0, 8.0),
    Variant("uniaxial", "payload on", 0.3, 4.0),  # marginal
    Variant("uniaxial", "none", 0.0),
    Variant("uniaxial", "none", 1.0),
]


#: loops whose growth depends strongly on their amplitude (at rest vs at the test's level)
AMPLITUDE_DEPENDENT: list[Variant] = [Variant("6dof", "payload on", K, 8.0) for K in (0, 0.3, 1)]


def compensator_path(case: str, payload: bool) -> Path:
    return COMPENSATORS / f"compensator_{case}_payload_{'on' if payload else 'off'}.json"


def variant_config(v: Variant, *, ramp_up_s: float | None = None):
    """The example config of ``v``'s table with its added delay (whole samples)."""
    raw = tomllib.loads((EXAMPLES / f"notional_{v.case}.toml").read_text(encoding="utf-8"))
    fs = float(raw["test"]["loop_rate_hz"])
    raw["lab"]["io_delay_samples"] = 1 + round(v.added_delay_ms * 1e-3 * fs)
    if ramp_up_s is not None:
        raw["run"]["ramp_up_s"] = ramp_up_s
    return config_from_dict(raw, str(EXAMPLES / f"notional_{v.case}.toml"))


def variant_compensator(v: Variant, names, fs: float) -> Compensator | None:
    """The variant's compensator with its feedback gain (``None``: uncompensated, K = 0)."""
    if v.compensation == "none":
        if v.feedback_gain == 0:
            return None
        c = Compensator.identity(names, fs)
    else:
        c = Compensator.load(compensator_path(v.case, v.compensation == "payload on"))
    return Compensator(
        c.names, c.fs, c.feedforward, np.full(c.n_act, v.feedback_gain), c.plants, c.info
    )


class FreeResponseSession(RTHSSession):
    """An RTHS session whose exciter is switched off ``exciter_off_s`` after the ramp-up
    (half a second of cosine fade), or never on (``exciter_off_s = 0``): the loop's free
    response, for measuring its growth (validation harness)."""

    exciter_off_s: float | None = None

    def drive(self, n_total: int, n_up: int) -> np.ndarray:
        u = super().drive(n_total, n_up)
        if self.exciter_off_s is None:
            return u
        if self.exciter_off_s <= 0:
            return np.zeros_like(u)
        fs = self.backend.fs
        k = n_up + round(self.exciter_off_s * fs)
        nr = round(0.5 * fs)
        w = np.ones_like(u)
        w[k : k + nr] = 0.5 * (1 + np.cos(np.pi * np.arange(min(nr, max(0, u.size - k))) / nr))
        w[k + nr :] = 0.0
        return u * w


@dataclass
class Measurement:
    """What a free response showed (growth 1/s, frequency Hz, the window used)."""

    kind: str  # "quiet start", "kick" or "ring-down"
    growth_per_s: float | None = None
    freq_hz: float | None = None
    envelope_growth_per_s: float | None = None
    window_s: tuple[float, float] | None = None
    limit_cycle: dict | None = None
    aborted_at_s: float | None = None
    velocity_rms: dict | None = None  # measured per actuator in the window (m/s)
    predicted_here: dict | None = None  # the gate's loop at that operating point
    note: str = ""


@dataclass
class Result:
    variant: Variant
    verdict: str
    small_amplitude: str
    predicted_growth: float
    predicted_hz: float
    band: tuple[float, float]
    rest_growth: float | None
    rest_hz: float | None
    gate_passed: bool
    excited_finished: bool
    excited_abort_s: float | None
    excited_slope: float | None
    measurement: Measurement
    predicted_modes: list = field(default_factory=list)
    test_velocity: dict | None = None  # the gate's test amplitude {actuator: RMS m/s}

    @property
    def window_level(self) -> float | None:
        """The window's RMS velocity over the test's (largest over the moving actuators)."""
        mv, tv = self.measurement.velocity_rms, self.test_velocity
        if not mv or not tv:
            return None
        top = max(tv.values())
        return max(mv[a] / v for a, v in tv.items() if v > 0.01 * top)

    @property
    def observed(self) -> str:
        """``diverges`` (the excited run aborted or the free response grew at the test
        amplitude) or ``steady``."""
        m = self.measurement
        if not self.excited_finished:
            return "diverges"
        if m.growth_per_s is not None and m.growth_per_s > 0 and m.kind != "ring-down":
            return "diverges"
        return "steady" if abs(self.excited_slope or 0.0) < STEADY_PER_S else "drifts"

    @property
    def compared_growth(self) -> float | None:
        """The predicted growth of the mode the free response showed (nearest frequency
        among the predicted least-damped modes) of the gate's loop linearised at the RMS
        velocities measured in the window (the amplitude the window measured: a nonlinear
        loop's growth depends on it); of the loop at the test amplitude where the backend
        cannot linearise at given velocities."""
        m = self.measurement
        modes = self.predicted_modes
        if m.predicted_here:
            modes = m.predicted_here["modes"]
        if m.freq_hz is None or not modes:
            return None
        return min(modes, key=lambda p: abs(p["freq_hz"] - m.freq_hz))["growth_per_s"]

    @property
    def growth_error(self) -> float | None:
        """Relative error of the measured growth against the prediction for the same mode."""
        g = self.compared_growth
        if g is None or self.measurement.growth_per_s is None or g == 0:
            return None
        return abs(self.measurement.growth_per_s - g) / abs(g)

    def meets_target(self) -> bool:
        if self.verdict == "stable":
            return self.observed == "steady"
        if self.verdict == "unstable":
            ok = self.observed == "diverges" and (self.measurement.growth_per_s or 0.0) > 0
            return ok and (self.growth_error is not None and self.growth_error <= TOLERANCE)
        lo, hi = self.band
        g = self.measurement.growth_per_s
        here = self.measurement.predicted_here
        mlo, mhi = here["growth_band_per_s"] if here else (lo, hi)
        return lo <= 0 <= hi and (g is None or mlo - 0.03 <= g <= mhi + 0.03)


def _rms_windows(X: np.ndarray, fs: float, w_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    w = max(1, round(w_s * fs))
    n = X.shape[0] // w
    r = np.sqrt(np.mean(X[: n * w].reshape(n, w, -1) ** 2, axis=1))
    return (np.arange(n) + 0.5) * w / fs, r


def _desired(record, actuators) -> np.ndarray:
    return np.column_stack([record.channel(f"xd_{a}") for a in actuators])


def excited_run(session: RTHSSession, path: Path) -> tuple[bool, float | None, float | None]:
    """``(finished, abort time, slope of ln RMS over the second half)``."""
    res = session.run(path, duration_s=DURATION_S, force=True, overwrite=True, signals=False)
    o = res.outcome
    if o.aborted:
        return False, o.abort_time_s, None
    rec = read_run(path)
    fs = rec.fs
    X = _desired(rec, session.setup.actuators)[res.n_up : res.n_end]
    t, r = _rms_windows(X, fs, 2.0)
    ratio = r / np.maximum(session.setup.predicted_rms, 1e-300)[None, :]
    lead = int(np.argmax(session.setup.predicted_rms))
    half = t >= t[-1] / 2
    slope = float(np.polyfit(t[half], np.log(ratio[half, lead]), 1)[0])
    return True, None, slope


def _window_modes(X: np.ndarray, fs: float, t0: float, t1: float, *, growing: bool = False):
    """The least-damped confirmed mode of ``X`` in ``[t0, t1]`` s — the one that dominates
    a free response's envelope. Model orders from high to low: a short window of few
    channels holds too few samples for the high ones (they split its mode in two). For a
    ``growing`` motion the halves of the window are not checked (on a nonlinear loop each
    half has its own amplitude, hence its own rate) and only a mode carrying at least
    :data:`MIN_SHARE` of the window's energy counts (what grows is what dominates); else
    the halves are checked on windows of ≥ 10 s."""
    seg = X[round(t0 * fs) : round(t1 * fs)]
    if seg.shape[0] < 0.75 * fs:
        return None
    long = not growing and seg.shape[0] >= 10 * fs
    modes = []
    for orders in ((30, 40, 50), (16, 24, 32), (8, 12, 16)):
        try:
            modes = stable_modes(seg, fs, band=(0.3, 20.0), orders=orders, halves=long)
        except RthsError:
            modes = []
        if growing:
            modes = [m for m in modes if m.share >= MIN_SHARE]
        if modes:
            break
    if not modes:
        return None
    return max(modes, key=lambda m: m.growth_per_s)


def _velocities(record, actuators, fs: float) -> np.ndarray:
    """The measured actuator velocities (m/s): LVDTs low-passed at 40 Hz, differentiated."""
    import scipy.signal

    L = np.column_stack([record.channel(f"lvdt_{a}") for a in actuators])
    sos = scipy.signal.butter(4, 40.0, fs=fs, output="sos")
    return np.gradient(scipy.signal.sosfiltfilt(sos, L, axis=0), axis=0) * fs


def predicted_at(session: RTHSSession, amplitude: dict | None) -> dict:
    """The gate's nominal loop at the operating point ``amplitude`` {actuator: RMS m/s}."""
    from rths.analysis.stability import operating_point
    from rths.rtloop.gate import loop_model

    plant = session.plant_model(amplitude=amplitude)
    op = operating_point(
        loop_model(session.setup, plant), session.backend.io_delay, name="measured",
        source="the backend's linear model at the measured RMS velocities",
    )  # fmt: skip
    return op.summary()


def flow_limit_velocity(session: RTHSSession) -> dict | None:
    """Per actuator, the RMS velocity (m/s) of a sine whose peak is the actuator's no-load
    velocity (the valve's flow limit), or ``None`` for a backend without valves."""
    rig = getattr(session.backend, "rig", None)
    acts = getattr(rig, "actuators", None) or []
    limits = [getattr(a, "no_load_velocity", None) for a in acts]
    if not limits or any(v is None for v in limits):
        return None
    return {a: float(v) / np.sqrt(2) for a, v in zip(session.setup.actuators, limits, strict=True)}


def free_response(
    session: FreeResponseSession, path: Path, kind: str, test_velocity: dict,
    expected_hz: float = 1.0, expected_growth: float = 0.0, kick_s: float = KICK_S[0],
) -> Measurement:  # fmt: skip
    """Run and measure a free response (module notes): ``kind`` is ``"quiet start"``,
    ``"kick"`` (excited for ``kick_s``, then free from the test's amplitude) or
    ``"ring-down"``. ``expected_hz``, ``expected_growth``: the predicted critical mode (its
    frequency sets the shortest window, :data:`MIN_PERIODS` periods; its growth what is
    left out before an abort). A growing motion's window ends where it leaves the test's
    range (``WINDOW[1]`` times the test's RMS velocity) or nears the valve's flow limit
    (:data:`FLOW_LIMIT_FRACTION` of :func:`flow_limit_velocity`), whichever comes first."""
    session.exciter_off_s = {"quiet start": 0.0, "kick": kick_s, "ring-down": EXCITED_S}[kind]
    res = session.run(path, duration_s=FREE_S, force=True, overwrite=True, signals=False)
    rec = read_run(path)
    fs = rec.fs
    acts = session.setup.actuators
    o = res.outcome
    end = round(o.abort_time_s * fs) if o.aborted else o.n_samples
    X = _desired(rec, acts)[:end]
    V = _velocities(rec, acts, fs)[:end]
    t, rv = _rms_windows(V, fs)
    sv = np.array([test_velocity[a] for a in acts])
    moving = sv > 0.01 * sv.max()
    ratio = np.max(rv[:, moving] / sv[None, moving], axis=1)
    limit = flow_limit_velocity(session)
    if limit is not None:
        lv = FLOW_LIMIT_FRACTION * np.array([limit[a] for a in acts])
        saturating = np.any(rv >= lv[None, :], axis=1)
    else:
        saturating = np.zeros(t.size, bool)
    m = Measurement(kind, aborted_at_s=o.abort_time_s if o.aborted else None)
    # before an abort the motion has left the linear range (what tripped it): leave out
    # the time the predicted growth takes to grow e-fold there (0.25 … 0.5 s)
    backoff = float(np.clip(1.0 / max(expected_growth, 1e-9), 0.25, 0.5)) if o.aborted else 0.25
    t_end = end / fs - backoff
    shortest = max(1.0, MIN_PERIODS / max(expected_hz, 0.1))
    if kind == "ring-down":
        # the free response after the exciter stops (its own, decaying amplitude)
        t0 = res.n_up / fs + EXCITED_S + 1.5
        t1 = min(t_end, t0 + 30.0)
    else:
        # while the growing motion passes the test's level: its RMS velocity up to
        # WINDOW[1] times the test's or to the valve's flow limit (the end of the linear
        # range), from WINDOW[0] times it or, for a fast growth, from the shortest window
        # before that
        start = res.n_up / fs + (0.5 if kind == "quiet start" else kick_s + 0.6)
        after = t >= start
        over = np.flatnonzero(after & ((ratio > WINDOW[1]) | saturating))
        t1 = min(t_end, t[over[0]] - 0.25 if over.size else np.inf)  # below it throughout
        t1 = min(t_end, max(t1, start + shortest))  # a kick may start near the top
        inside = np.flatnonzero(after & (t <= t1) & (ratio >= WINDOW[0]))
        if inside.size == 0:
            m.note = "never reached the test amplitude"
            t0 = start
        else:
            t0 = max(start, min(t[inside[0]] - 0.25, t1 - shortest))
    m.window_s = (float(t0), float(t1))
    if t1 - t0 < 0.75:
        m.note = (m.note + "; " if m.note else "") + "the free response ended before a window"
        return m
    sl = slice(round(t0 * fs), round(t1 * fs))
    m.velocity_rms = {a: float(v) for a, v in zip(acts, V[sl].std(axis=0), strict=True)}
    mode = _window_modes(X, fs, t0, t1, growing=kind != "ring-down")
    if mode is None:
        m.note = (m.note + "; " if m.note else "") + "no mode confirmed in the window"
    else:
        m.growth_per_s, m.freq_hz = mode.growth_per_s, mode.freq_hz
        try:
            m.envelope_growth_per_s = envelope_growth(
                X, fs, mode.freq_hz, window_s=(t0 + 1.0 / max(mode.freq_hz, 0.5), t1)
            )
        except RthsError:
            m.envelope_growth_per_s = None
    if session.backend.linear_model() is not None:
        m.predicted_here = predicted_at(session, m.velocity_rms)
    if kind != "quiet start" and not o.aborted:
        m.limit_cycle = _limit_cycle(X, fs, t0)  # the record's last 20 s, all free
    return m


def _limit_cycle(X: np.ndarray, fs: float, after_s: float) -> dict | None:
    """A steady oscillation at the end of a free response (its last 20 s, all after
    ``after_s``, when the response is free): its frequency, RMS of the leading channel and
    the envelope's coefficient of variation."""
    import scipy.signal

    n = round(20.0 * fs)
    if X.shape[0] - round(after_s * fs) < n:
        return None
    seg = X[-n:]
    lead = int(np.argmax(seg.std(axis=0)))
    f, p = scipy.signal.welch(seg[:, lead], fs, nperseg=min(n, round(16 * fs)))
    band = (f > 0.3) & (f < 20)
    f0 = float(f[band][np.argmax(p[band])])
    _, r = _rms_windows(seg[:, lead : lead + 1], fs, max(1.0, 2.0 / f0))
    cv = float(r.std() / max(r.mean(), 1e-300))
    return {"freq_hz": f0, "rms_m": float(seg[:, lead].std()), "envelope_cv": cv,
            "steady": cv < 0.1}  # fmt: skip


def run_variant(v: Variant, work: Path) -> Result:
    """Predict, run and measure one variant (records go to ``work``)."""
    work.mkdir(parents=True, exist_ok=True)
    cfg = variant_config(v)
    probe = RTHSSession(cfg)
    comp = variant_compensator(v, probe.setup.actuators, probe.setup.fs)
    session = FreeResponseSession(cfg, compensator=comp)
    gate = session.gate()
    s = gate.summary()
    deciding = s["test_amplitude"]
    rest = s.get("at_rest") or {}
    tag = v.name.replace(" ", "_").replace("=", "").replace("+", "d")
    finished, abort_s, slope = excited_run(session, work / f"{tag}_excited.h5")
    grows = gate.label != "stable" or not finished
    velocity = gate.amplitude or dict.fromkeys(session.setup.actuators, 1.0)
    f_c = s["critical_hz"] or 1.0
    if grows:
        # a loop that grows faster at rest than at the test's amplitude starts quiet: its own
        # critical mode grows out of the converter noise, alone, through the test's level;
        # one that grows faster at amplitude (or decays at rest) is kicked to the test's
        # level. The other start where the first shows no mode (a loop so fast that it
        # aborts during the kick, a quiet start that never grows)
        free_session = FreeResponseSession(variant_config(v, ramp_up_s=0.1), compensator=comp)
        g_c = s["growth_per_s"]
        kinds = ["kick", "quiet start"]
        if (rest.get("growth_per_s") or -np.inf) > max(s["growth_per_s"], 0.0):
            kinds.reverse()
        files = {"kick": f"{tag}_kick.h5", "quiet start": f"{tag}_free.h5"}
        m = None
        for kind in kinds:
            for kick in KICK_S if kind == "kick" else (0.0,):
                new = free_response(
                    free_session, work / files[kind], kind, velocity, f_c, g_c, kick_s=kick
                )
                if m is None or new.growth_per_s is not None:
                    m = new
                if new.growth_per_s is not None and "never reached" not in new.note:
                    break
            if m.growth_per_s is not None:
                break
    else:
        free_session = FreeResponseSession(cfg, compensator=comp)
        m = free_response(free_session, work / f"{tag}_free.h5", "ring-down", velocity, f_c)
    return Result(
        v, gate.label, s["small_amplitude"], s["growth_per_s"], s["critical_hz"],
        tuple(s["growth_band_per_s"]), rest.get("growth_per_s"), rest.get("critical_hz"),
        gate.passed, finished, abort_s, slope, m, deciding["modes"], gate.amplitude,
    )  # fmt: skip


def growth_along_amplitude(v: Variant, work: Path, *, levels: int = 12) -> list[str]:
    """An amplitude-dependent loop's growth as its quiet start grows (the comparison rule's
    evidence): consecutive windows of :data:`MIN_PERIODS` periods (at least 0.8 s) from 0.05
    times the test's RMS velocity to the valve's flow limit, each with its measured growth
    (matrix pencil) and the gate's loop linearised at the window's RMS velocities (same
    mode). Returns the table's lines."""
    work.mkdir(parents=True, exist_ok=True)
    cfg = variant_config(v, ramp_up_s=0.1)
    probe = RTHSSession(cfg)
    comp = variant_compensator(v, probe.setup.actuators, probe.setup.fs)
    session = FreeResponseSession(cfg, compensator=comp)
    gate = session.gate()
    test = gate.amplitude
    session.exciter_off_s = 0.0
    path = work / (v.name.replace(" ", "_").replace("=", "").replace("+", "d") + "_sweep.h5")
    res = session.run(path, duration_s=FREE_S, force=True, overwrite=True, signals=False)
    rec = read_run(path)
    fs, acts = rec.fs, session.setup.actuators
    end = round(res.outcome.abort_time_s * fs) if res.outcome.aborted else res.outcome.n_samples
    X, V = _desired(rec, acts)[:end], _velocities(rec, acts, fs)[:end]
    t, rv = _rms_windows(V, fs)
    tv = np.array([test[a] for a in acts])
    moving = tv > 0.01 * tv.max()
    ratio = np.max(rv[:, moving] / tv[None, moving], axis=1)
    limit = flow_limit_velocity(session)
    top = FLOW_LIMIT_FRACTION * np.array([limit[a] for a in acts]) if limit else np.inf
    free = t >= res.n_up / fs + 0.5
    first = np.flatnonzero(free & (ratio >= 0.05))
    over = np.flatnonzero(free & np.any(rv >= top, axis=1))
    t_end = (t[over[0]] - 0.25) if over.size else end / fs - 0.5
    length = max(0.8, MIN_PERIODS / max(gate.critical_hz, 0.1))  # the pencil takes ≥ 0.75 s
    lines = [
        f"{v.name}: growth along the amplitude of its quiet start (test level "
        f"{max(tv):.3f} m/s RMS; at rest the gate predicts {gate.verdict.at_rest.growth_per_s:+.3f}"
        f"/s, at the test level {gate.growth_per_s:+.3f}/s)",
        f"{'window (s)':>14} {'v/v_test':>8} {'meas g @Hz':>15} {'pred g':>7} {'err':>5}",
    ]
    t0 = t[first[0]] - 0.25 if first.size else t_end
    while t0 + length <= t_end + 1e-9 and len(lines) < levels + 2:
        t1 = t0 + length
        sl = slice(round(t0 * fs), round(t1 * fs))
        vel = {a: float(x) for a, x in zip(acts, V[sl].std(axis=0), strict=True)}
        level = max(vel[a] / test[a] for a, m in zip(acts, moving, strict=True) if m)
        mode = _window_modes(X, fs, t0, t1, growing=True)
        if mode is None:
            lines.append(f"{t0:6.2f}–{t1:6.2f} {level:8.2f} {'no mode':>15}")
        else:
            modes = predicted_at(session, vel)["modes"]
            g = min(modes, key=lambda p: abs(p["freq_hz"] - mode.freq_hz))["growth_per_s"]
            err = abs(mode.growth_per_s - g) / abs(g) if g else float("nan")
            lines.append(
                f"{t0:6.2f}–{t1:6.2f} {level:8.2f} {mode.growth_per_s:+8.3f} @{mode.freq_hz:5.2f} "
                f"{g:+7.3f} {100 * err:4.0f}%"
            )
        t0 = t1
    return lines


def table_lines(results: list[Result]) -> list[str]:
    """The validation table, one line per variant."""
    head = (
        f"{'variant':<30} {'verdict':<9} {'pred g (1/s) @Hz':>18} {'band':>17} "
        f"{'rest g @Hz':>15} {'excited run':>16} {'free response':>13} {'v/v_test':>8} "
        f"{'meas g @Hz':>15} {'env g':>7} {'pred g':>7} {'err':>6} ok"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        m = r.measurement
        run = "finished" if r.excited_finished else f"abort {r.excited_abort_s:.1f}s"
        if r.excited_finished and r.excited_slope is not None:
            run += f" {r.excited_slope:+.3f}"
        meas = "—" if m.growth_per_s is None else f"{m.growth_per_s:+.3f} @{m.freq_hz:.2f}"
        env = "—" if m.envelope_growth_per_s is None else f"{m.envelope_growth_per_s:+.3f}"
        err = "—" if r.growth_error is None else f"{100 * r.growth_error:.0f}%"
        if m.kind == "ring-down" and r.growth_error is not None:
            err = f"({err})"  # reported, not targeted (LEGEND)
        here = "—" if r.compared_growth is None else f"{r.compared_growth:+.3f}"
        level = "—" if r.window_level is None else f"{r.window_level:.2f}"
        rest = "—" if r.rest_growth is None else f"{r.rest_growth:+.3f} @{r.rest_hz:.2f}"
        lines.append(
            f"{r.variant.name:<30} {r.verdict:<9} {r.predicted_growth:+8.3f} @{r.predicted_hz:6.2f}"
            f"  [{r.band[0]:+.3f},{r.band[1]:+.3f}] {rest:>15} {run:>16} {m.kind:>13} "
            f"{level:>8} {meas:>15} {env:>7} {here:>7} {err:>6} "
            f"{'yes' if r.meets_target() else 'NO'}"
        )
        if m.limit_cycle and m.limit_cycle.get("steady"):
            lc = m.limit_cycle
            lines.append(
                f"{'':<30} small amplitude: {r.small_amplitude}; after the ring-down a limit "
                f"cycle at {lc['freq_hz']:.2f} Hz, {1e6 * lc['rms_m']:.0f} µm RMS"
            )
        if m.note:
            lines.append(f"{'':<30} {m.note}")
    return lines


#: how to read the table (printed under it by the benchmark)
LEGEND = (
    "pred g @Hz, band: the gate's verdict at the test amplitude; rest g: the loop at rest.",
    "v/v_test: the free-response window's RMS velocity over the test's (largest actuator).",
    "meas g: the measured growth (matrix pencil), env g: the envelope's; pred g: the gate's "
    "loop linearised at the window's RMS velocities, same mode (the comparison rule: a "
    "nonlinear loop's growth depends on its amplitude); err: |meas g − pred g| / |pred g|.",
    "Target: stable → steady; unstable → diverges, meas g > 0 and err ≤ 25 %; marginal → "
    "band straddles 0 and meas g within the window's band ± 0.03/s.",
    "(err): a ring-down's, reported, not targeted: a loop predicted stable rings down onto the "
    "small-amplitude limit cycle the gate warns of (growth ≈ 0 there, the modes it shows are "
    "the cycle's and its harmonics), where a relative error of rates near zero says little.",
)


def confusion(results: list[Result]) -> dict:
    """Predicted verdict × observed outcome counts."""
    obs = ("steady", "drifts", "diverges")
    table = {p: dict.fromkeys(obs, 0) for p in ("stable", "marginal", "unstable")}
    for r in results:
        table[r.verdict][r.observed] += 1
    return table


def confusion_lines(results: list[Result]) -> list[str]:
    table = confusion(results)
    obs = ("steady", "drifts", "diverges")
    lines = [f"{'predicted / observed':<22}" + "".join(f"{o:>10}" for o in obs)]
    for p, row in table.items():
        lines.append(f"{p:<22}" + "".join(f"{row[o]:>10d}" for o in obs))
    return lines
