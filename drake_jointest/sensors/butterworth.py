"""The Butterworth low-pass (§V-B's prefilters, the simulated sensors' bandwidth) and its
zero-phase (forward-backward) use, without ``scipy.signal``: importing it costs 0.5-0.7 s of
CPU (it pulls in ``scipy.stats``), a fifth of a fresh ``estimate``, which uses three of its
functions, and a simulation uses one. These follow SciPy 1.17's arithmetic step for step
(the same numpy operations in the same order): on SciPy 1.17.1 the sections, the
steady-state states and the filtered signals are SciPy's to the last bit (measured);
tests/test_butterworth.py compares them with ``scipy.signal`` on orders 1-12.

* :func:`butter_lowpass_sos` = ``signal.butter(order, cutoff_hz, fs=rate, output="sos")``
  (:func:`butter_lowpass_ba` its transfer function, which the simulated sensors use):
  analog prototype poles (``buttap``), ``lp2lp_zpk`` at the pre-warped cut-off, the bilinear
  transform (``bilinear_zpk``), and ``zpk2sos``'s pairing (digital, "nearest": the sections
  ordered by their poles' distance to the unit circle, the closest last, the gain in the
  first), ported from SciPy (BSD-3-Clause);
* :func:`sosfilt_zi` = ``signal.sosfilt_zi`` (steady state for a unit step);
* :func:`sosfiltfilt` = ``signal.sosfiltfilt(sos, x, axis=0)`` (odd extension by 3 × taps).
"""

from __future__ import annotations

import numpy as np

from drake_jointest.jit import kernel


def butter_lowpass_zpk(order: int, cutoff_hz: float, sample_rate_hz: float
                       ) -> tuple[np.ndarray, np.ndarray, float]:
    """(zeros, poles, gain) of the digital Butterworth low-pass: ``buttap``, ``lp2lp_zpk`` at
    the pre-warped cut-off, ``bilinear_zpk``."""
    N = int(order)
    Wn = 2.0 * float(cutoff_hz) / float(sample_rate_hz)   # butter: normalized to Nyquist
    fs = 2.0
    warped = 2 * fs * np.tan(np.pi * Wn / fs)              # iirfilter: pre-warp
    m = np.arange(-N + 1, N, 2, dtype=np.float64)          # buttap
    p = -np.exp(1j * np.pi * m / (2 * N))
    z = np.asarray([], dtype=np.float64)
    wo = float(warped)                                     # lp2lp_zpk
    z, p, k = wo * z, wo * p, 1.0 * wo ** N
    fs2 = 2.0 * fs                                         # bilinear_zpk
    z_z = np.concatenate(((fs2 + z) / (fs2 - z), -np.ones(N)))
    p_z = (fs2 + p) / (fs2 - p)
    k_z = k * np.real(np.prod(fs2 - z) / np.prod(fs2 - p))
    return z_z, p_z, float(k_z)


def butter_lowpass_sos(order: int, cutoff_hz: float, sample_rate_hz: float) -> np.ndarray:
    """Digital Butterworth low-pass, second-order sections (n_sections, 6)."""
    return _zpk2sos(*butter_lowpass_zpk(order, cutoff_hz, sample_rate_hz))


def butter_lowpass_ba(order: int, cutoff_hz: float, sample_rate_hz: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the digital Butterworth low-pass (``signal.butter(order, cutoff_hz,
    fs=rate)``; zpk2tf: b = k poly(z), a = poly(p), real for conjugate poles)."""
    z, p, k = butter_lowpass_zpk(order, cutoff_hz, sample_rate_hz)
    return np.asarray(k * _poly(z), dtype=float), np.asarray(np.real(_poly(p)), dtype=float)


def _poly(roots) -> np.ndarray:
    """``numpy.poly``: the monic polynomial of ``roots``, real when they are conjugates."""
    roots = np.asarray(roots)
    a = np.ones((1,), dtype=roots.dtype)
    for r in roots:
        a = np.convolve(a, np.array([1, -r], dtype=roots.dtype), mode="full")
    if issubclass(a.dtype.type, np.complexfloating):
        roots = np.asarray(roots, complex)
        if np.all(np.sort(roots) == np.sort(roots.conjugate())):
            a = a.real.copy()
    return a


def _single_zpksos(z, p, k) -> np.ndarray:
    """One section from up to two zeros and poles (zpk2tf: b = k poly(z), a = poly(p))."""
    sos = np.zeros(6)
    z, p = np.atleast_1d(z), np.atleast_1d(p)
    b = k * _poly(z) if z.size else np.array([float(k)])
    a = _poly(p) if p.size else np.ones(1)
    sos[3 - len(b):3] = b
    sos[6 - len(a):6] = a
    return sos


def _cplxreal(z) -> tuple[np.ndarray, np.ndarray]:
    """(one of each conjugate pair, averaged; the real values), sorted as SciPy sorts them."""
    z = np.atleast_1d(z)
    if z.size == 0:
        return z, z
    tol = 100 * np.finfo((1.0 * z).dtype).eps
    z = z[np.lexsort((abs(z.imag), z.real))]
    real_indices = abs(z.imag) <= tol * abs(z)
    zr = z[real_indices].real
    if len(zr) == len(z):
        return np.array([]), zr
    z = z[~real_indices]
    zp, zn = z[z.imag > 0], z[z.imag < 0]
    if len(zp) != len(zn):
        raise ValueError("a complex root has no conjugate")
    same_real = np.diff(zp.real) <= tol * abs(zp[:-1])
    diffs = np.diff(np.concatenate(([0], same_real, [0])))
    for start, stop in zip(np.nonzero(diffs > 0)[0], np.nonzero(diffs < 0)[0] + 1):
        for chunk in (zp[start:stop], zn[start:stop]):
            chunk[...] = chunk[np.lexsort([abs(chunk.imag)])]
    return (zp + zn.conj()) / 2, zr


def _nearest(fro, to, which: str) -> int:
    order = np.argsort(np.abs(fro - to))
    if which == "any":
        return int(order[0])
    mask = np.isreal(fro[order])
    if which == "complex":
        mask = ~mask
    return int(order[np.nonzero(mask)[0][0]])


def _zpk2sos(z, p, k) -> np.ndarray:
    """``scipy.signal.zpk2sos(z, p, k)`` of a digital filter (pairing "nearest")."""
    p = np.concatenate((p, np.zeros(max(len(z) - len(p), 0))))
    z = np.concatenate((z, np.zeros(max(len(p) - len(z), 0))))
    n_sections = (max(len(p), len(z)) + 1) // 2
    if len(p) % 2 == 1:
        p = np.concatenate((p, [0.0]))
        z = np.concatenate((z, [0.0]))
    z = np.concatenate(_cplxreal(z))
    p = np.concatenate(_cplxreal(p))
    k = float(np.real(k))

    def worst(q):  # digital: the pole closest to the unit circle
        return int(np.argmin(np.abs(1 - np.abs(q))))

    sos = np.zeros((n_sections, 6))
    for si in range(n_sections - 1, -1, -1):   # the worst sections last
        i = worst(p)
        p1 = p[i]
        p = np.delete(p, i)
        if np.isreal(p1) and np.isreal(p).sum() == 0:     # the last real pole
            j = _nearest(z, p1, "real")
            z1 = z[j]
            z = np.delete(z, j)
            sos[si] = _single_zpksos([z1, 0], [p1, 0], 1)
        elif (len(p) + 1 == len(z) and not np.isreal(p1) and np.isreal(p).sum() == 1
              and np.isreal(z).sum() == 1):                # must pair with a complex zero
            j = _nearest(z, p1, "complex")
            z1 = z[j]
            z = np.delete(z, j)
            sos[si] = _single_zpksos([z1, z1.conj()], [p1, p1.conj()], 1)
        else:
            if np.isreal(p1):
                reals = np.flatnonzero(np.isreal(p))
                j = int(reals[worst(p[reals])])
                p2 = p[j]
                p = np.delete(p, j)
            else:
                p2 = p1.conj()
            if len(z) > 0:
                j = _nearest(z, p1, "any")
                z1 = z[j]
                z = np.delete(z, j)
                if not np.isreal(z1):
                    sos[si] = _single_zpksos([z1, z1.conj()], [p1, p2], 1)
                elif len(z) > 0:
                    j = _nearest(z, p1, "real")
                    z2 = z[j]
                    z = np.delete(z, j)
                    sos[si] = _single_zpksos([z1, z2], [p1, p2], 1)
                else:
                    sos[si] = _single_zpksos([z1], [p1, p2], 1)
            else:
                sos[si] = _single_zpksos([], [p1, p2], 1)
    sos[0][:3] *= k
    return sos


def sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """Each section's state (n_sections, 2) in steady state for a unit step input."""
    sos = np.asarray(sos, dtype=float)
    zi = np.empty((sos.shape[0], 2))
    scale = 1.0
    for section in range(sos.shape[0]):
        b, a = sos[section, :3], sos[section, 3:]
        if a[0] != 1.0:
            b, a = b / a[0], a / a[0]
        companion_t = np.array([[-a[1], 1.0], [-a[2], 0.0]])   # scipy.linalg.companion(a).T
        zi[section] = scale * np.linalg.solve(np.eye(2) - companion_t, b[1:] - a[1:] * b[0])
        scale *= np.sum(b) / np.sum(a)
    return zi


@kernel
def _sosfilt(sos, x, z):
    """Cascaded direct-form-II-transposed sections along axis 0 of ``x`` (T, m), from the
    section states ``z`` (n_sections, 2, m), updated in place; returns y (T, m)."""
    T, m = x.shape
    y = np.empty((T, m))
    for c in range(m):
        for n in range(T):
            v = x[n, c]
            for s in range(sos.shape[0]):
                out = sos[s, 0] * v + z[s, 0, c]
                z[s, 0, c] = sos[s, 1] * v - sos[s, 4] * out + z[s, 1, c]
                z[s, 1, c] = sos[s, 2] * v - sos[s, 5] * out
                v = out
            y[n, c] = v
    return y


def padding_length(sos: np.ndarray) -> int:
    """Samples of odd extension at each end (sosfiltfilt's default, 3 × the taps)."""
    taps = 2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return 3 * taps


def sosfiltfilt(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Forward-backward filtering of ``x`` (T,) or (T, m) along axis 0, the ends extended
    by odd reflection and each pass started in steady state at its first sample."""
    sos = np.ascontiguousarray(sos, dtype=float)
    x = np.asarray(x, dtype=float)
    one_d = x.ndim == 1
    x2 = x[:, None] if one_d else x
    edge = padding_length(sos)
    if x2.shape[0] <= edge:
        raise ValueError(f"the signal must be longer than the padding of {edge} samples")
    ext = np.concatenate((2 * x2[0:1] - x2[edge:0:-1], x2,
                          2 * x2[-1:] - x2[-2:-(edge + 2):-1]), axis=0)
    zi = sosfilt_zi(sos)[:, :, None]
    y = _sosfilt(sos, np.ascontiguousarray(ext), zi * ext[0][None, None, :])
    y = _sosfilt(sos, np.ascontiguousarray(y[::-1]), zi * y[-1][None, None, :])[::-1]
    y = y[edge:-edge]
    return np.ascontiguousarray(y[:, 0] if one_d else y)


def dc_group_delay(sos: np.ndarray) -> float:
    """The group delay at zero frequency [samples] of the sections ``sos``: per section
    H(z) = B(z⁻¹)/A(z⁻¹), τ(0) = Σ k b_k / Σ b_k − Σ k a_k / Σ a_k, summed over the cascade
    (2.176 for the 2nd-order 100 Hz Butterworth at 1 kHz)."""
    k = np.arange(3.0)
    sos = np.asarray(sos, dtype=float)
    return float(sum(k @ s[:3] / s[:3].sum() - k @ s[3:] / s[3:].sum() for s in sos))


def linear_detrend(x: np.ndarray) -> np.ndarray:
    """``x`` (T,) or (T, m) less its least-squares straight line along axis 0
    (``scipy.signal.detrend(x, axis=0)``)."""
    x = np.asarray(x, dtype=float)
    T = x.shape[0]
    A = np.column_stack([np.arange(1, T + 1, dtype=float) / T, np.ones(T)])
    coef, *_ = np.linalg.lstsq(A, x.reshape(T, -1), rcond=None)
    return (x.reshape(T, -1) - A @ coef).reshape(x.shape)
