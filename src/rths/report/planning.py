"""Figures of the planning analysis (``rths analyze``)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rths.analysis.planning import PlanResult
from rths.io.jsonfile import write_json
from rths.progress import ProgressCallback, step
from rths.report.plotting import new_figure, save_figure

if TYPE_CHECKING:
    from rths.models.notional import NotionalSystem

__all__ = ["judged_against", "planning_report", "variant_figures", "write_planning_figures"]


def _db(x):
    return 10 * np.log10(np.maximum(x, 1e-300))


def _mark_modes(ax, plan: PlanResult) -> None:
    for m in plan.modes:
        ax.axvline(m.freq_hz, color="0.5", lw=0.8, ls=":")
        ax.annotate(
            f"{m.freq_hz:.2f} Hz {m.shape}",
            (m.freq_hz, 0.98),
            xycoords=("data", "axes fraction"),
            xytext=(3, 0),
            textcoords="offset points",
            va="top",
            rotation=90,
            fontsize=7,
            color="0.3",
        )


def write_planning_figures(plan: PlanResult, out: Path, title: str = "") -> dict[str, Path]:
    """Write the planning figures to ``out``; returns ``{name: path}``."""
    out = Path(out)
    f = plan.freq
    figs: dict[str, Path] = {}

    fig, ax = new_figure(height=5)
    ax.plot(f, _db(plan.psd_coupled), "k", lw=2.2, label="coupled (assembled full system)")
    ax.plot(f, _db(plan.psd_tphs), "C1--", lw=1.4, label="TPHS")
    ax.plot(f, _db(plan.psd_darby), "C0", lw=1.2, label="Darby / transfer path")
    fe = plan.fe_sdof.fe_hz
    ax.axvline(fe, color="C3", lw=1.2, label=f"f_E (SDOF idealisation) = {fe:.2f} Hz")
    if np.isfinite(plan.fe_observed_hz):
        ax.axvline(
            plan.fe_observed_hz,
            color="C3",
            ls="--",
            lw=1.0,
            label=f"Darby within {plan.tolerance_db:g} dB above {plan.fe_observed_hz:.2f} Hz",
        )
    _mark_modes(ax, plan)
    ax.set(
        xlabel="frequency (Hz)",
        ylabel="ground force PSD (dB re 1 N²/Hz)",
        title=title + " — total lateral force to ground",
        xlim=(0, f[-1]),
    )
    ax.legend(fontsize=8, loc="lower left")
    figs["ground_force_psd"] = save_figure(fig, out / "ground_force_psd.png")

    fig, ax = new_figure(height=5)
    ax.plot(f, _db(plan.psd_coupled), "k", lw=2.2, label="coupled, all six directions")
    ax.plot(
        f, _db(plan.psd_lateral_only), "C2", lw=1.4, label="coupled in the lateral direction only"
    )
    ax.plot(f, _db(plan.psd_darby), "C0", lw=1.0, alpha=0.7, label="Darby")
    _mark_modes(ax, plan)
    ax.set(
        xlabel="frequency (Hz)",
        ylabel="ground force PSD (dB re 1 N²/Hz)",
        title=title + " — lateral-only coupling (the source's uniaxial test)",
        xlim=(0, f[-1]),
    )
    ax.text(
        0.99, 0.98, "the gap to 'all six directions' is what a uniaxial test misses",
        transform=ax.transAxes, ha="right", va="top", fontsize=8, color="0.3",
    )  # fmt: skip
    ax.legend(fontsize=8, loc="lower left")
    figs["lateral_only"] = save_figure(fig, out / "lateral_only.png")

    fig, ax = new_figure(height=5)
    ax.plot(f, _db(plan.psd_coupled), "k", lw=2.2, label="coupled")
    peak_err = dict(zip(plan.psd_delayed, plan.delay_peak_error_db, strict=False))
    for i, (d, psd) in enumerate(sorted(plan.psd_delayed.items())):
        label = f"TPHS, transfer delay {d:g} ms"
        if d and peak_err.get(d):
            label += f" (peaks {min(peak_err[d]):+.1f} … {max(peak_err[d]):+.1f} dB)"
        ax.plot(f, _db(psd), color=f"C{i + 1}", lw=1.2, label=label)
    _mark_modes(ax, plan)
    ax.set(
        xlabel="frequency (Hz)",
        ylabel="ground force PSD (dB re 1 N²/Hz)",
        title=title + " — sensitivity to transfer-system delay",
        xlim=(0, f[-1]),
    )
    ax.legend(fontsize=8, loc="lower left")
    figs["delay_sensitivity"] = save_figure(fig, out / "delay_sensitivity.png")

    fig, ax = new_figure(height=4.5)
    for i, name in enumerate(plan.interface):
        rms = np.sqrt(np.trapezoid(plan.actuator_psd[:, i], f))
        if rms > 0:
            ax.semilogy(f, plan.actuator_psd[:, i], label=f"{name} (RMS {rms:.3g})")
    ax.set(
        xlabel="frequency (Hz)",
        ylabel="PSD (m²/Hz or rad²/Hz)",
        title=title + " — interface motion the table will be commanded (TPHS)",
        xlim=(0, f[-1]),
    )
    ax.legend(fontsize=8)
    figs["actuator_psd"] = save_figure(fig, out / "actuator_psd.png")
    return figs


def planning_report(
    config_path: str | Path,
    out: str | Path,
    *,
    system: NotionalSystem | None = None,
    progress: ProgressCallback | None = None,
) -> dict:
    """Plan the test of a config file: figures and ``summary.json`` in ``out``.

    ``system`` is the config's notional system when the caller has built it already (an FE
    support is reduced once, not twice); ``progress`` sees the steps ``"planning"`` and
    ``"figures"`` (:func:`rths.progress.step`). Returns the summary dictionary (also written
    to ``out/summary.json``).
    """
    from rths.analysis.planning import plan_test
    from rths.io.config import load_config
    from rths.models.notional import notional_from_config
    from rths.models.substructures import is_fe

    cfg = load_config(config_path)
    system = notional_from_config(cfg) if system is None else system
    a = cfg.analysis
    with step(progress, "planning"):
        plan = plan_test(system, a.f_max_hz, a.n_freq, tuple(a.delays_ms), a.tolerance_db)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with step(progress, "figures"):
        figs = write_planning_figures(plan, out, title=cfg.name)
    summary = {
        "config": str(config_path),
        "name": cfg.name,
        "coupling": system.coupling,
        "judged_against": judged_against(system.coupling, plan),
        **plan.summary(),
        "figures": {k: str(v) for k, v in figs.items()},
    }
    if is_fe(system):
        summary["support_reduction"] = system.support.reduction_summary()
    write_json(summary, out / "summary.json")
    return summary


def judged_against(coupling: str, plan: PlanResult) -> dict:
    """What the test's run will be compared with, said before any test.

    A uniaxial test (``coupling = "lateral"``) couples the lateral direction only: the
    table cannot follow the support's rocking, so its run is judged first against the TPHS
    prediction of its own lateral-only coupling; the full system stays beside it as what a
    uniaxial test misses (the source's case for a 6-DOF table). A 6-DOF test is judged
    against the full system. Returns ``{"reference", "note"}``; the note quotes the largest
    of the plan's ``lateral_only_error_db_at_modes`` (lateral-only coupling − full system).
    """
    miss = [float(e) for e in plan.lateral_only_error_db_at_modes]
    worst = max(miss, key=abs) if miss else 0.0
    where = ""
    if miss:
        k = miss.index(worst)
        where = f" ({worst:+.1f} dB at {plan.modes[k].freq_hz:.2f} Hz {plan.modes[k].shape})"
    if coupling == "lateral":
        note = (
            "uniaxial test: the table cannot follow the support's rocking, so the run is "
            "judged first against the TPHS prediction of its own lateral-only coupling; the "
            f"full-system comparison shows what a uniaxial test misses{where} — the case for "
            "a 6-DOF table"
        )
        ref = "TPHS of the test's own (lateral-only) coupling"
    else:
        note = (
            "6-DOF test: the run is judged against the full system; a uniaxial test of the "
            f"same system would miss{where or ' nothing measurable'}"
        )
        ref = "full system"
    return {"reference": ref, "note": note}


def _first(value):
    while isinstance(value, list | tuple) and value:
        value = value[0]
    return value


def variant_figures(
    rows: list[dict], out: Path, *, axis: dict | None, tolerance_db: float
) -> list[tuple[str, str]]:
    """Figures of a planning study; ``(caption, file name)`` pairs.

    With a varied key (``axis``: ``key``, ``unit``, ``unit_factor`` SI per unit, ``others``
    the further varied keys): the Darby error at each coupled mode and f_E (closed form and
    observed) against it, one line per combination of the other keys (up to four, else
    their mean), the mean over the samples with their range shaded. Without one (sampled
    keys only): their distributions.
    """
    ok = [r for r in rows if r.get("status") == "ok" and "darby_error_db_at_modes" in r]
    if not ok:
        return []
    shapes = [m["shape"] for m in ok[0]["coupled_modes"]]
    n_modes = max(len(r["darby_error_db_at_modes"]) for r in ok)
    figures = []
    if axis is None:
        fig, ax = new_figure(height=4.2)
        for j in range(n_modes):
            err = [
                r["darby_error_db_at_modes"][j] for r in ok if len(r["darby_error_db_at_modes"]) > j
            ]
            label = shapes[j] if j < len(shapes) else f"mode {j + 1}"
            ax.hist(err, bins=max(5, min(30, len(err) // 2)), alpha=0.6, label=label)
        for t in (-tolerance_db, tolerance_db):
            ax.axvline(t, color="C3", ls="--", lw=1)
        ax.set(
            xlabel="Darby − coupled at the mode (dB)",
            ylabel="variants",
            title="Darby error at the coupled modes over the samples",
        )
        ax.legend(fontsize=8)
        figures.append(
            ("Darby error at the coupled modes", save_figure(fig, out / "darby_error.png").name)
        )
        return figures
    key, unit, factor = axis["key"], axis.get("unit") or "SI", axis.get("unit_factor") or 1.0
    others = axis.get("others", [])
    groups: dict[str, list[dict]] = {}
    for r in ok:
        label = ", ".join(f"{k} = {_first(r['values'].get(k)):.4g}" for k in others)
        groups.setdefault(label, []).append(r)
    if len(groups) > 4:  # too many lines to read: the mean over the other keys, range shaded
        groups = {f"mean over {', '.join(others)}, range shaded": ok}
    styles = ["-", "--", ":", "-."]
    if axis.get("sampled"):  # a sampled key: each variant a point, no lines between them
        styles = ["none"]

    def series(members, get):
        xs = sorted({_first(r["values"][key]) for r in members})
        mean, lo, hi = [], [], []
        for x in xs:
            vals = [
                v
                for r in members
                if _first(r["values"][key]) == x
                for v in [get(r)]
                if v is not None
            ]
            mean.append(np.mean(vals) if vals else np.nan)
            lo.append(np.min(vals) if vals else np.nan)
            hi.append(np.max(vals) if vals else np.nan)
        return np.array(xs) / factor, np.array(mean), np.array(lo), np.array(hi)

    fig, ax = new_figure(height=4.8)
    for g, (label, members) in enumerate(groups.items()):
        for j in range(n_modes):

            def get(r, j=j):
                e = r["darby_error_db_at_modes"]
                return e[j] if j < len(e) else None

            x, m, lo, hi = series(members, get)
            name = shapes[j] if j < len(shapes) else f"mode {j + 1}"
            ax.plot(
                x,
                m,
                ls=styles[g % len(styles)],
                marker="o",
                ms=3,
                color=f"C{j}",
                label=f"{name}" + (f" ({label})" if label else ""),
            )
            if np.any(hi > lo):
                ax.fill_between(x, lo, hi, color=f"C{j}", alpha=0.15)
    ax.axhspan(
        -tolerance_db,
        tolerance_db,
        color="C2",
        alpha=0.12,
        label=f"Darby within ±{tolerance_db:g} dB",
    )
    ax.set(
        xlabel=f"{key} ({unit})",
        ylabel="Darby − coupled at the mode (dB)",
        title="Where Darby/TPA is within tolerance: error at each coupled mode",
    )
    ax.legend(fontsize=7, ncol=2)
    figures.append(
        (
            f"Darby error at the coupled modes against {key}",
            save_figure(fig, out / "darby_error_vs_key.png").name,
        )
    )
    fig, ax = new_figure(height=4.2)
    for g, (label, members) in enumerate(groups.items()):
        suffix = f" ({label})" if label else ""
        x, m, _, _ = series(members, lambda r: r["fe_sdof"]["fe_hz"])
        ax.plot(
            x,
            m,
            ls=styles[g % len(styles)],
            color="C3",
            marker="o",
            ms=3,
            label="f_E, SDOF closed form" + suffix,
        )
        x, m, lo, hi = series(members, lambda r: r["fe_observed_hz"])
        ax.plot(
            x,
            m,
            ls=styles[g % len(styles)],
            color="C0",
            marker="s",
            ms=3,
            label=f"Darby within {tolerance_db:g} dB above" + suffix,
        )
        if np.any(hi > lo):
            ax.fill_between(x, lo, hi, color="C0", alpha=0.15)
    ax.set(xlabel=f"{key} ({unit})", ylabel="frequency (Hz)", title="Coupling bandwidth f_E")
    ax.legend(fontsize=8)
    figures.append((f"f_E against {key}", save_figure(fig, out / "fe_vs_key.png").name))
    return figures
