"""What a compensator does to the test above its band: predicted and measured content.

The high-frequency policy
-------------------------
A low-pass inverse compensator gains a lot above the tracking band. The source (Franco 2016,
App. B, figures 8.3 and 8.11) judged its final compensator, which went above its own 40 dB,
by what that gain does to the test: the measured displacement spectra above the band stayed
well below the in-band level given the noise floor. The policy here states that judgement
as a number: for every actuator the test moves, the RMS above the band of the *command*
and of the *measured displacement* must stay below ``max_ratio`` (default 10 %) of their
RMS in the band. A fixed cap on the gain up to Nyquist remains available as an option.

Loop and spectra (per actuator, the loop of :mod:`rths.rtloop.kernel`)
----------------------------------------------------------------------
With ``u = C x_d + K (x_d − x_m)``, the table ``x = A (u + n_u)`` and the LVDT
``x_m = x + n_L`` (``A`` the command → LVDT response of a block identification, I/O delay
included; ``n_u`` the command converter's noise, ``n_L`` the LVDT's)::

    u   = [(C + K) x_d − K (n_L + A n_u)] / (1 + A K)
    x_m = [A (C + K) x_d + A n_u + n_L] / (1 + A K)

``x_d`` is the desired displacement: the test's own spectrum plus the noise the numerical
substructure passes on from the force sensors (:func:`rths.transfer.iteration.desired_noise_psd`).
The three sources are independent, so their one-sided PSDs (m²/Hz) add through
``|·|²`` (:func:`loop_spectra`). ``u`` is the digital command (what a record holds), so the
command converter's noise appears in ``x_m`` only.

Ratios
------
``ratio = sqrt(∫_{f > hi} G df / ∫_{0 < f ≤ hi} G df)`` with ``hi`` the band's upper edge and
the integrals up to Nyquist (:func:`above_band_ratio`; on records: Welch PSDs of the
steady window, :func:`measured_above_band`). An actuator the test hardly moves (desired
in-band RMS below :data:`DRIVEN_SHARE` of the largest) has only noise in its band, so its
ratio says nothing about the compensator; it is reported but not judged (:func:`driven`).
Likewise an actuator the test moves less than the LVDT's own noise (:func:`above_lvdt_noise`):
above the band its displacement is the floor and its command the floor fed back through
``K``, whatever the compensator.

The band
--------
The band is where the test moves the table (:func:`tracking_band`): from the test band's
lower edge up to the larger of its upper edge and the exciter's cutoff. The analysis band
of a test can be narrower than its motion (the uniaxial example analyses 0.5–10 Hz of a
20 Hz drive); what the table must track, and what counts as in-band motion, is all of it.

Converter noise floors
----------------------
A converter of range ``±R`` with ``b`` bits and white noise of RMS ``σ`` has a white floor of
variance ``σ² + q²/12`` (``q = 2R/2^b``, the quantisation step), i.e. a one-sided PSD
``2 (σ² + q²/12) / fs`` up to Nyquist (:func:`converter_floor_psd`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rths.errors import DataError

if TYPE_CHECKING:
    from rths.models.notional import NotionalSystem

__all__ = [
    "DRIVEN_SHARE",
    "AboveBandPolicy",
    "NoiseFloors",
    "above_band_ratio",
    "above_lvdt_noise",
    "converter_floor_psd",
    "driven",
    "loop_spectra",
    "measured_above_band",
    "tracking_band",
]

#: an actuator whose desired in-band RMS is below this share of the largest is not judged
DRIVEN_SHARE = 0.01


def tracking_band(system: NotionalSystem) -> tuple[float, float]:
    """Band (Hz) the table must track for a test (module notes): ``(band_hz[0],
    max(band_hz[1], exciter cutoff))`` of a :class:`rths.models.notional.NotionalSystem`."""
    lo, hi = (float(b) for b in system.band_hz)
    return lo, max(hi, float(system.exciter.cutoff_hz))


def converter_floor_psd(noise_rms: float, fs: float, *, range_: float = 0.0, bits: int = 0):
    """One-sided white PSD (unit²/Hz) of a converter: noise ``σ`` plus quantisation of a
    ``±range_`` span in ``bits`` bits (none when ``bits`` is 0), up to ``fs/2``."""
    if not (np.isfinite(noise_rms) and noise_rms >= 0 and fs > 0):
        raise DataError(f"a noise floor needs σ ≥ 0 and fs > 0, got σ={noise_rms}, fs={fs}")
    var = float(noise_rms) ** 2
    if bits:
        q = 2.0 * float(range_) / 2.0 ** int(bits)
        var += q * q / 12.0
    return 2.0 * var / float(fs)


@dataclass(frozen=True)
class NoiseFloors:
    """White noise floors of the rig's channels, one-sided PSDs.

    Attributes
    ----------
    lvdt : float
        LVDT channel (m²/Hz).
    command : float
        Command converter (m²/Hz).
    force : float
        Each force-sensor channel (N²/Hz).
    source : str
        Where the numbers come from (``"[lab] converters"``, ``"measured"``, ...).
    """

    lvdt: float
    command: float = 0.0
    force: float = 0.0
    source: str = ""

    def __post_init__(self):
        for name in ("lvdt", "command", "force"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise DataError(f"noise floor {name} must be finite and ≥ 0, got {v}")

    @classmethod
    def from_converters(cls, converters, fs: float) -> NoiseFloors:
        """Floors of a :class:`rths.io.config_lab.ConvertersConfig` at the rate ``fs``."""

        def floor(c):
            return converter_floor_psd(c.noise, fs, range_=c.range, bits=c.bits)

        return cls(
            floor(converters.lvdt),
            floor(converters.command),
            floor(converters.force),
            "[lab] converters",
        )

    def rms(self, name: str, fs: float) -> float:
        """RMS over ``0 … fs/2`` of the floor ``name``."""
        return float(np.sqrt(getattr(self, name) * fs / 2.0))

    def summary(self, fs: float) -> dict:
        """JSON-ready RMS values of the floors and their source."""
        return {
            "lvdt_rms_m": self.rms("lvdt", fs),
            "command_rms_m": self.rms("command", fs),
            "force_rms_n": self.rms("force", fs),
            "source": self.source,
        }


def loop_spectra(
    plant: np.ndarray,
    feedforward: np.ndarray,
    feedback: np.ndarray,
    desired: np.ndarray,
    noise: NoiseFloors,
):
    """Predicted PSDs ``(G_uu, G_mm)`` of the command and the measured displacement.

    Parameters
    ----------
    plant, feedforward : (n_freq, ...) complex
        ``A`` and ``C`` on the grid (any matching shape, e.g. ``(n_freq, n_act)``).
    feedback : float or array
        ``K`` (or its frequency response, e.g. ``K e^{−iω/fs}``).
    desired : (n_freq, ...) m²/Hz
        PSD of ``x_d`` (test spectrum plus propagated noise).
    noise : NoiseFloors
        ``lvdt`` and ``command`` floors (module notes).

    Returns
    -------
    (G_uu, G_mm) : m²/Hz, the shape of ``plant``.
    """
    A = np.asarray(plant, complex)
    C = np.asarray(feedforward, complex)
    K = np.asarray(feedback)
    G = np.asarray(desired, float)
    S = 1.0 / (1.0 + A * K)
    nu = noise.command * np.abs(A) ** 2
    g_uu = np.abs((C + K) * S) ** 2 * G + np.abs(K * S) ** 2 * (noise.lvdt + nu)
    g_mm = np.abs(A * (C + K) * S) ** 2 * G + np.abs(S) ** 2 * (noise.lvdt + nu)
    return g_uu, g_mm


def above_band_ratio(freq: np.ndarray, psd: np.ndarray, band_hi: float) -> np.ndarray:
    """``sqrt(Σ_{f>hi} G / Σ_{0<f≤hi} G)`` along axis 0 (a uniform grid up to Nyquist).

    Returns ``inf`` where the band holds nothing.
    """
    f = np.asarray(freq, float)
    G = np.asarray(psd, float)
    above = G[f > band_hi].sum(axis=0)
    inside = G[(f > 0) & (f <= band_hi)].sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.sqrt(np.where(inside > 0, above / np.where(inside > 0, inside, 1.0), np.inf))
    return r


def above_lvdt_noise(in_band_rms: np.ndarray, noise: NoiseFloors, fs: float) -> np.ndarray:
    """Mask of the actuators whose desired in-band RMS reaches the LVDT's noise RMS
    (``0 … fs/2``): the ones the test moves above the sensor's own noise.

    Below it the measured displacement above the band is the LVDT's floor and the command
    above the band that floor fed back through ``K``, whatever the compensator: no design
    can change either ratio, and none is to blame (the transverse Y1 of a soft, heavy
    system moves 4.7 µm RMS beside a 5.2 µm floor; the floor alone puts 105 % of its
    in-band RMS above the band). Such an actuator is not judged, as one below
    :data:`DRIVEN_SHARE`.
    """
    return np.asarray(in_band_rms, float) >= noise.rms("lvdt", fs)


def driven(in_band_rms: np.ndarray) -> np.ndarray:
    """Mask of the actuators the test moves: in-band RMS ≥ :data:`DRIVEN_SHARE` × the largest."""
    r = np.asarray(in_band_rms, float)
    top = np.max(r) if r.size else 0.0
    return r >= DRIVEN_SHARE * top if top > 0 else np.zeros(r.shape, bool)


def measured_above_band(
    signals: dict[str, np.ndarray], fs: float, band_hi: float, nperseg: int = 4096
) -> dict[str, dict]:
    """Above-band ratios of records (Welch PSDs, Hann, 50 % overlap, mean removed).

    Parameters
    ----------
    signals : dict
        ``{name: (n,)}`` records at ``fs`` (e.g. ``cmd_X1``, ``lvdt_X1``).
    band_hi : float
        Upper edge of the test band (Hz).

    Returns
    -------
    dict
        ``{name: {"ratio", "in_band_rms", "above_band_rms"}}`` (RMS in the records' unit).
    """
    from rths.signals.spectral import auto_psd

    names = list(signals)
    x = np.column_stack([np.asarray(signals[n], float) for n in names])
    n = x.shape[0]
    seg = int(min(nperseg, 2 ** int(np.floor(np.log2(max(n // 4, 16))))))
    f, P = auto_psd(x, fs, nperseg=seg)
    df = float(f[1] - f[0])
    r = above_band_ratio(f, P, band_hi)
    inside = np.sqrt(P[(f > 0) & (f <= band_hi)].sum(axis=0) * df)
    above = np.sqrt(P[f > band_hi].sum(axis=0) * df)
    return {
        nm: {
            "ratio": float(r[i]),
            "in_band_rms": float(inside[i]),
            "above_band_rms": float(above[i]),
        }
        for i, nm in enumerate(names)
    }


@dataclass(frozen=True)
class AboveBandPolicy:
    """The high-frequency policy a design must meet (module notes).

    Attributes
    ----------
    max_ratio : float
        Largest above-band RMS over in-band RMS, command and measured displacement.
    hf_limit_db : float or None
        Optional fixed cap on the compensator's gain up to Nyquist (dB).
    """

    max_ratio: float = 0.10
    hf_limit_db: float | None = None

    def __post_init__(self):
        if not (np.isfinite(self.max_ratio) and self.max_ratio > 0):
            raise DataError(f"max_ratio must be positive, got {self.max_ratio}")
        if self.hf_limit_db is not None and not np.isfinite(self.hf_limit_db):
            raise DataError(f"hf_limit_db must be finite, got {self.hf_limit_db}")

    def excess(
        self, command_ratio: float, lvdt_ratio: float, hf_gain_db: float, judged: bool = True
    ) -> tuple[float, str]:
        """How far a design is over the policy: ``(factor, reason)``; factor ≤ 1 meets it.

        The factor is the worst of ``ratio/max_ratio`` (command and LVDT, only when
        ``judged``) and, with a cap, ``10^((gain − cap)/20)``.
        """
        lim = f"{100 * self.max_ratio:g} %"
        parts = []
        if judged:
            for what, r in (("command", command_ratio), ("displacement", lvdt_ratio)):
                f = r / self.max_ratio
                parts.append(
                    (f, f"above-band {what} RMS {100 * r:.1f} %, {f:.2f}× the limit of {lim}")
                )
        if self.hf_limit_db is not None:
            over = hf_gain_db - self.hf_limit_db
            parts.append(
                (
                    10 ** (over / 20),
                    f"gain up to Nyquist {hf_gain_db:.1f} dB, {over:.1f} dB over the "
                    f"{self.hf_limit_db:g} dB cap",
                )
            )
        if not parts:
            return 0.0, ""
        factor, what = max(parts, key=lambda p: p[0])
        return float(factor), what

    def describe(self) -> str:
        """The policy in words, for messages."""
        text = f"above-band RMS ≤ {100 * self.max_ratio:g} % of in-band"
        if self.hf_limit_db is not None:
            text += f", gain up to Nyquist ≤ {self.hf_limit_db:g} dB"
        return text

    def summary(self) -> dict:
        return {"max_ratio": self.max_ratio, "hf_limit_db": self.hf_limit_db}
