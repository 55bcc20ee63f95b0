"""Reproducible Gaussian noise whose only random *state* is a sample counter in the context.

Design (documented choice, see the sensors package docstring): Drake's ``RandomSource`` draws
its default seed from a process-wide counter, and pydrake cannot fix it at construction, so a
config ``seed`` could not reach it without every caller remembering
``diagram.SetRandomContext``. Instead each noisy sensor owns a :class:`GaussianStream`: a
*counter-based* generator where the standard-normal row for sample ``n`` is a pure function of
``(seed, stream, n)``. The sensor keeps ``n`` in its discrete state, so the random state lives
in the Drake context: cloning a context, re-initializing it or replaying from a saved state
reproduces the signals exactly, and the same ``seed`` gives identical signals in any process.

Rows are produced in blocks of ``BLOCK_SIZE // width`` samples by NumPy's PCG64 seeded with
``SeedSequence([seed, stream, block])`` (independent streams per sensor and block) and cached,
so a step costs one array lookup.

Conversions between datasheet densities and per-sample standard deviations live here too, so
every sensor uses the same convention.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

#: Numbers per generated block (512 kB); a block holds BLOCK_SIZE // width samples.
BLOCK_SIZE = 1 << 16


def stream_id(name: str) -> int:
    """A stable integer for a stream name (independent of PYTHONHASHSEED)."""
    return zlib.crc32(name.encode("utf-8"))


def white_noise_std(density: np.ndarray | float, rate_hz: float) -> np.ndarray:
    """Per-sample standard deviation of white noise of the given density sampled at rate_hz.

    ``sigma_d = density * sqrt(rate_hz)`` (density in units/sqrt(Hz)); this is the usual
    discretization of continuous white noise with ``E[eta(t) eta(tau)] = density^2
    delta(t - tau)`` averaged over one sample period ``1/rate_hz`` (Wang et al. 2013,
    eq. (11), sigma_w for the gyroscope and sigma_a for the accelerometer).
    """
    return np.asarray(density, dtype=float) * math.sqrt(rate_hz)


def random_walk_step_std(density: np.ndarray | float, rate_hz: float) -> np.ndarray:
    """Per-sample increment std of a random walk ``beta_dot = eta_beta`` (rate random walk).

    ``beta[n+1] = beta[n] + density * sqrt(1/rate_hz) * w[n]``, so that
    ``Var(beta(t) - beta(0)) = density^2 t`` (Wang et al. 2013, gyro bias model, sigma_beta).
    """
    return np.asarray(density, dtype=float) / math.sqrt(rate_hz)


class GaussianStream:
    """Standard-normal rows ``w[n]`` (``width`` channels), a pure function of (seed, stream, n).

    Not a system: the owning sensor stores ``n`` in its context and calls :meth:`row`.
    """

    def __init__(self, *, seed: int, stream: int, width: int):
        if not (isinstance(seed, (int, np.integer)) and seed >= 0):
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self._seed = int(seed)
        self._stream = int(stream)
        self._width = int(width)
        self._rows = max(1, BLOCK_SIZE // self._width)
        self._block_index = -1
        self._block = np.empty((0, self._width))

    @property
    def width(self) -> int:
        return self._width

    def block(self, b: int) -> np.ndarray:
        """The (rows, width) standard-normal samples of block ``b`` (read only)."""
        if b != self._block_index:
            rng = np.random.Generator(np.random.PCG64(
                np.random.SeedSequence([self._seed, self._stream, b])))
            self._block = rng.standard_normal((self._rows, self._width))
            self._block.flags.writeable = False
            self._block_index = b
        return self._block

    def row(self, n: int) -> np.ndarray:
        """The standard-normal row of sample ``n`` (n >= 0)."""
        b, i = divmod(n, self._rows)
        return self.block(b)[i]

    def rows(self, start: int, count: int) -> np.ndarray:
        """Rows ``start .. start+count-1`` as a (count, width) array (the same numbers as
        :meth:`row`; copied block by block)."""
        out = np.empty((count, self._width))
        k = 0
        while k < count:
            b, i = divmod(start + k, self._rows)
            take = min(self._rows - i, count - k)
            out[k:k + take] = self.block(b)[i:i + take]
            k += take
        return out
