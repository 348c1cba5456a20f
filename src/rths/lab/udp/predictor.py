"""The controller's ride-through: a command predicted when the host's has not arrived.

A real-time controller whose next target is late does not hold the previous one (a step
the rig, its force sensors and the numerical model downstream all see); it extrapolates
the recent commands, and continues from the real ones when they resume. This is the
predictor of the predictor–corrector scheme of Nakashima and Masaoka (1999) for real-time
hybrid testing, which OpenFresco's xPC-target controllers also run (polynomial
extrapolation of the last displacement commands while the integrator is late, then hold).

Here, per input channel independently, a polynomial of degree ``order`` in the sample
index is fitted by least squares to the last ``window`` commands received (their own
sample indices: commands that arrived late, after the tick that needed them, count too),
and evaluated at the sample whose command is missing:

.. math::  \\hat u(s) = \\sum_i w_i(s)\\, u(s_i), \\qquad
           w(s) = a(s)^T (A^T A)^{-1} A^T,\\quad A_{ij} = x_i^j,\\ a_j(s) = x(s)^j,

with ``x = (s − s_newest)/window``. The weights reproduce every polynomial of degree
``order`` exactly, so for a smooth command the error is the fit's remainder: for
``u = A sin(ω t)`` (``ω`` in rad per sample) it is at most
``A ω^(p+1)/(p+1)! · Σ_i |w_i| |s_i − s|^(p+1)`` (Taylor's remainder at ``s``, which the
weights carry to the prediction).
``window > order + 1`` averages the converter noise and the host's high-frequency content
instead of amplifying it (a cubic through the last four points multiplies white noise by
~450 seven samples ahead; a quadratic least-squares fit over sixteen by ~2.6, and by
~3.9 ten ahead).

At most ``max_ticks`` consecutive samples are predicted past the newest received command;
after that the last predicted value is held (and the controller's watchdog ramps the table
to neutral if the host stays silent). Predictions are clipped to each channel's limit.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CommandPredictor"]


class CommandPredictor:
    """Least-squares polynomial extrapolation of the received commands (module docstring).

    Parameters
    ----------
    n_channels : input channels (one value per channel and sample)
    order : degree of the polynomial (0: hold the newest received command)
    window : commands fitted (``≥ order + 1``)
    max_ticks : samples predicted past the newest received command at most (0: never
        predict: every missed tick holds, the behaviour without ride-through)
    limits : per-channel magnitude limit of a predicted command (``inf``: none)
    """

    def __init__(
        self,
        n_channels: int,
        *,
        order: int = 2,
        window: int = 16,
        max_ticks: int = 32,
        limits: np.ndarray | None = None,
    ):
        if not (0 <= order <= 5 and window >= order + 1 and max_ticks >= 0):
            raise ValueError(
                f"need 0 <= order <= 5, window >= order + 1, max_ticks >= 0; got order "
                f"{order}, window {window}, max_ticks {max_ticks}"
            )
        self.order, self.window, self.max_ticks = int(order), int(window), int(max_ticks)
        self._s = np.zeros(window, np.int64)  # ring of sample indices ...
        self._v = np.zeros((window, n_channels))  # ... and their commands
        self._n = 0  # how many are in
        self._pos = 0  # where the next one goes
        lim = np.full(n_channels, np.inf) if limits is None else np.asarray(limits, float)
        self._lim = np.where(np.isfinite(lim) & (lim > 0), lim, np.inf)
        # the weights of a full, gap-free history, for every horizon (the ordinary case)
        self._steady = np.stack(
            [self.weights(np.arange(-window + 1, 1), h) for h in range(1, max_ticks + 1)]
        ) if max_ticks else np.zeros((0, window))  # fmt: skip

    def reset(self) -> None:
        """Forget the history (a new exchange)."""
        self._n = self._pos = 0

    @property
    def newest(self) -> int | None:
        """The sample index of the newest command in the history (None: empty)."""
        return None if self._n == 0 else int(self._s[(self._pos - 1) % self.window])

    def received(self, sample: int, values: np.ndarray) -> None:
        """A command of the host for ``sample`` (ignored unless newer than the newest)."""
        if self._n and sample <= self._s[(self._pos - 1) % self.window]:
            return
        p = self._pos
        self._s[p] = sample
        self._v[p] = values
        self._pos = (p + 1) % self.window
        self._n = min(self._n + 1, self.window)

    def weights(self, offsets: np.ndarray, target: int) -> np.ndarray:
        """The weights ``w`` of ``û(target) = Σ w_i u(offsets_i)`` (the fit of degree
        ``min(order, len(offsets) − 1)``; offsets and target in samples)."""
        x = np.asarray(offsets, float)
        p = min(self.order, x.shape[0] - 1)
        scale = float(self.window)
        A = np.vander(x / scale, p + 1, increasing=True)
        a = np.vander(np.array([target / scale]), p + 1, increasing=True)[0]
        return a @ np.linalg.pinv(A)

    def predict(self, sample: int, out: np.ndarray) -> bool:
        """The predicted command for ``sample`` into ``out``; False (``out`` untouched:
        hold) when the history is empty, prediction is off, or ``sample`` lies more than
        ``max_ticks`` past the newest received command."""
        n = self._n
        if n == 0:
            return False
        newest = int(self._s[(self._pos - 1) % self.window])
        h = sample - newest
        if not 1 <= h <= self.max_ticks:
            return False
        idx = (self._pos - n + np.arange(n)) % self.window  # oldest → newest
        s = self._s[idx]
        if n == self.window and s[0] == newest - self.window + 1:
            w = self._steady[h - 1]
        else:
            w = self.weights(s - newest, h)
        np.clip(w @ self._v[idx], -self._lim, self._lim, out=out)
        return True
