"""Input checks shared by the signal-processing modules (internal)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rths.errors import DataError
from rths.models.lti import Port, make_ports

__all__ = ["as_channels", "as_ports", "check_finite"]


def check_finite(a: np.ndarray, what: str, names: Sequence[str] | None = None) -> None:
    """Raise :class:`DataError` naming the first non-finite value of ``a``.

    ``a`` is ``(n_samples,)`` or ``(n_samples, n_channels)`` (or a frequency stack); the
    message names the channel (column) and the sample (row) of the first bad value.
    """
    finite = np.isfinite(a)
    if finite.all():
        return
    bad = np.argwhere(~finite)[0]
    kind = "NaN" if np.isnan(a[tuple(bad)]) else "infinite value"
    where = what
    if a.ndim >= 2:
        col = int(bad[1])
        label = names[col] if names is not None and col < len(names) else f"channel {col}"
        where = f"{what}[{label}]"
    n_bad = int((~finite).sum())
    raise DataError(
        f"{kind} at index {int(bad[0])} ({n_bad} non-finite value(s) in total)",
        where=where,
        hint="remove or interpolate the bad samples before estimating spectra",
    )


def as_channels(x, what: str) -> np.ndarray:
    """Return ``x`` as a float ``(n_samples, n_channels)`` array (a 1-D input is 1 channel)."""
    a = np.asarray(x)
    if np.iscomplexobj(a):
        raise DataError("complex time series are not supported (expected real samples)", where=what)
    try:
        a = a.astype(float, copy=False)
    except (TypeError, ValueError) as exc:
        raise DataError(f"cannot read as numbers: {exc}", where=what) from None
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise DataError(
            f"expected (n_samples, n_channels), got an array of shape {a.shape}", where=what
        )
    if a.shape[1] == 0:
        raise DataError("no channels", where=what)
    return a


def as_ports(ports, n: int, prefix: str, what: str) -> tuple[Port, ...]:
    """Channel ports from ``Port``/``str`` items, or default names ``prefix0, prefix1, …``."""
    if ports is None:
        return make_ports(n, "", prefix)
    out = tuple(p if isinstance(p, Port) else Port(str(p)) for p in ports)
    if len(out) != n:
        raise DataError(f"{len(out)} channel names for {n} channels", where=what)
    return out
