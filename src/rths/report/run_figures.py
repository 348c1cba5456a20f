"""Figures of an RTHS run: spectra against the references, tracking, time histories."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rths.io.records import RunRecord
from rths.report.plotting import new_figure, save_figure

if TYPE_CHECKING:
    from collections.abc import Sequence

if TYPE_CHECKING:  # run_report writes these figures: no import back at run time
    from rths.report.run_report import RunComparison

__all__ = ["above_band_figure", "ground_force_figure", "overview_figure", "tracking_figure"]


def _db(x):
    return 10 * np.log10(np.maximum(x, 1e-300))


def ground_force_figure(c: RunComparison, path: Path, title: str = "") -> Path:
    """Ground-force PSD: RTHS vs full-system reference vs TPHS vs Darby, resonances marked."""
    fig, ax = new_figure(height=5.2)
    f = c.freq
    sel = (f > 0) & (f <= 1.5 * c.band_hz[1])
    ax.plot(f[sel], _db(c.psd_reference[sel]), "k", lw=2.2, label="full-system reference test")
    ax.plot(f[sel], _db(c.psd_rths[sel]), "C3", lw=1.3, label="RTHS")
    ax.plot(f[sel], _db(c.psd_tphs[sel]), "C1--", lw=1.0, label="TPHS prediction")
    if not np.allclose(c.psd_test_coupling, c.psd_tphs, rtol=1e-6):
        ax.plot(
            f[sel],
            _db(c.psd_test_coupling[sel]),
            "C2--",
            lw=1.0,
            label="TPHS with the test's coupling only",
        )
    ax.plot(f[sel], _db(c.psd_darby[sel]), "C0", lw=1.0, alpha=0.8, label="Darby estimate")
    for r in c.resonances:
        f_pk = r.get("f_ref_line_hz", r["f_ref_hz"])  # where the dB are read
        ax.axvline(f_pk, color="0.6", ls=":", lw=0.8)
        ax.annotate(
            f"{r['shape']}: RTHS {r['err_db']:+.2f} dB, Darby {r['darby_err_db']:+.1f} dB",
            (f_pk, 0.02),
            xycoords=("data", "axes fraction"),
            rotation=90,
            fontsize=7,
            xytext=(3, 0),
            textcoords="offset points",
            color="0.25",
        )
    ax.axvspan(*c.band_hz, color="0.9", zorder=-1, label=f"band (RMS error {c.rms_err_db:.2f} dB)")
    ax.set(
        xlabel="frequency (Hz)",
        ylabel="PSD (dB re 1 N²/Hz)",
        title=(title + " — " if title else "") + "total lateral force to ground",
        xlim=(0, f[sel][-1]),
    )
    ax.legend(fontsize=8, loc="lower left")
    return save_figure(fig, path)


def above_band_figure(
    record: RunRecord,
    actuators: Sequence[str],
    c: RunComparison,
    path: Path,
    lvdt_floor: float | None = None,
) -> Path:
    """Command and LVDT spectra of the steady window up to Nyquist, per actuator, the band
    shaded and the LVDT converter's floor drawn (as the source's figure 8.11); the legend
    carries each measured above-band ratio."""
    from rths.signals.spectral import auto_psd

    fs = record.fs
    sl = slice(round(c.window_s[0] * fs), round(c.window_s[1] * fs))
    names = [f"{k}_{a}" for k in ("cmd", "lvdt") for a in actuators]
    x = np.column_stack([record.channel(n)[sl] for n in names])
    f, P = auto_psd(x, fs, nperseg=min(4096, max(256, x.shape[0] // 8)))
    fig, axes = new_figure(2, 1, width=9, height=7.5, sharex=True)
    axes = np.atleast_1d(axes).ravel()
    pos = f > 0
    na = len(actuators)
    for row, (kind, label) in enumerate((("command_ratio", "command"), ("lvdt_ratio", "LVDT"))):
        ax = axes[row]
        for i, a in enumerate(actuators):
            m = c.above_band.get(a, {})
            tag = f"{a}: {100 * m.get(kind, np.nan):.2f} %" + ("" if m.get("judged", True) else
                                                              " (not moved)")  # fmt: skip
            ax.semilogy(f[pos], P[pos, row * na + i], lw=0.8, label=tag)
        ax.axvspan(0, c.above_band_policy.get("band_hi_hz", c.band_hz[1]), color="0.9", zorder=0)
        if label == "LVDT" and lvdt_floor is not None:
            ax.axhline(lvdt_floor, color="k", ls="--", lw=1, label="converter noise floor")
        ax.set_ylabel(f"{label} PSD (m²/Hz)")
        ax.legend(fontsize=7, ncol=3, loc="upper right", title="above-band / in-band RMS",
                  title_fontsize=7)  # fmt: skip
    pol = c.above_band_policy
    axes[0].set_title(
        f"Above the band (> {pol.get('band_hi_hz', c.band_hz[1]):g} Hz): policy ≤ "
        f"{100 * pol.get('max_ratio', np.nan):g} %"
        f" — {'met' if pol.get('met') else 'NOT met'}"
    )
    axes[-1].set_xlabel("frequency (Hz)")
    axes[-1].set_xlim(0, fs / 2)
    return save_figure(fig, path)


def tracking_figure(
    record: RunRecord,
    actuators: Sequence[str],
    window_s: tuple[float, float],
    path: Path,
    span_s: float = 2.0,
) -> Path:
    """Desired vs measured actuator displacement over a slice of the steady window."""
    fs = record.fs
    i0 = int(window_s[0] * fs)
    sl = slice(i0, i0 + int(span_s * fs))
    n = len(actuators)
    fig, axes = new_figure(n, 1, width=8, height=1.6 * n + 1, sharex=True)
    axes = np.atleast_1d(axes).ravel()
    t = np.arange(record.n_samples)[sl] / fs
    for ax, a in zip(axes, actuators, strict=True):
        xd = record.channel(f"xd_{a}")[sl] * 1e3
        xm = record.channel(f"lvdt_{a}")[sl] * 1e3
        ax.plot(t, xd, "k", lw=1.2, label="desired (numerical)")
        ax.plot(t, xm, "C3", lw=0.9, label="measured (LVDT)")
        ax.set_ylabel(f"{a} (mm)")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title("tracking of the transfer system")
    return save_figure(fig, path)


def overview_figure(
    record: RunRecord, actuators: Sequence[str], path: Path, events: Sequence[dict] = ()
) -> Path:
    """Time histories of a whole run: ground force, commands, ramp and mode, events."""
    fs = record.fs
    t = np.arange(record.n_samples) / fs
    fig, axes = new_figure(3, 1, width=9, height=7, sharex=True)
    axes = axes.ravel()
    g = sum(record.channel(f"num_G{i}x") for i in range(1, 5))
    axes[0].plot(t, g, "C0", lw=0.6)
    axes[0].set_ylabel("lateral ground force (N)")
    for a in actuators:
        axes[1].plot(t, record.channel(f"cmd_{a}") * 1e3, lw=0.6, label=a)
    axes[1].set_ylabel("command (mm)")
    axes[1].legend(fontsize=7, ncol=6, loc="upper right")
    axes[2].plot(t, record.channel("ramp"), "k", lw=1, label="ramp")
    axes[2].plot(t, record.channel("mode") / 3, "C2", lw=1, label="mode / 3")
    axes[2].set_ylabel("ramp, mode")
    axes[2].set_xlabel("time (s)")
    axes[2].legend(fontsize=7)
    for ev in events:
        if ev["kind"] in ("abort", "backend"):
            for ax in axes:
                ax.axvline(ev["time_s"], color="C3", lw=1)
            axes[0].annotate(
                f"{ev['kind']}: {ev['message']} {ev['channel']}",
                (ev["time_s"], 0.95),
                xycoords=("data", "axes fraction"),
                fontsize=8,
                color="C3",
                va="top",
            )
    axes[0].set_title("run overview")
    return save_figure(fig, path)
