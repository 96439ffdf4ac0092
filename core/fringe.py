"""Phase-shifted fringes: N-step phase decoding and multi-frequency (temporal) unwrapping.

The image processor's side of the fringe code: from the N images of each fringe level it gets
the wrapped phase φ and the modulation B; the levels, coarse to fine, unwrap the finest phase.
Where noise moves a coarse phase by more than π/ratio, the fringe order comes out wrong: the
outliers real sensors show on dark or glossy surfaces.
"""

from __future__ import annotations

import numpy as np


def shifts(steps: int) -> np.ndarray:
    """(N,) float: the phase shifts δ_k = 2πk/N of an N-step sequence."""
    return 2 * np.pi * np.arange(steps) / steps


def decode_phase(sin_sum, cos_sum, steps: int, shots: int = 1):
    """Wrapped phase and modulation from ``Σ I_k·sin δ_k`` and ``Σ I_k·cos δ_k``.

    For images I_k = a + b·cos(φ + δ_k), summed over k and over M shots:
    Σ I sin δ = −(N·M/2)·b·sin φ and Σ I cos δ = (N·M/2)·b·cos φ.

    Parameters
    ----------
    sin_sum, cos_sum : (n,) float
        The two sums over N steps and M shots (DN).
    steps, shots : int
        N and M.

    Returns
    -------
    phase : (n,) float
        φ wrapped to [0, 2π).
    modulation : (n,) float
        b, the fringe amplitude (DN).

    Examples
    --------
    >>> d = shifts(4)
    >>> images = 100 + 40 * np.cos(1.0 + d)
    >>> phase, b = decode_phase([images @ np.sin(d)], [images @ np.cos(d)], 4)
    >>> round(float(phase[0]), 6), round(float(b[0]), 6)
    (1.0, 40.0)
    """
    s, c = np.asarray(sin_sum), np.asarray(cos_sum)
    phase = np.mod(np.arctan2(-s, c), 2 * np.pi)
    return phase, 2.0 / (steps * shots) * np.hypot(s, c)


def unwrap(wrapped, counts):
    """Absolute phase of the finest level from wrapped phases of levels coarse to fine.

    Parameters
    ----------
    wrapped : (L, n) float
        Wrapped phase per level, in [0, 2π).
    counts : (L,) int
        Fringes across the pattern per level; the first is 1 (its phase is absolute).

    Returns
    -------
    phase : (n,) float
        Unwrapped phase of the finest level: 2π·count·x / width for pattern position x.
    residual : (n,) float
        Largest disagreement (rad) between a level and its coarser neighbour scaled up;
        near π, the fringe order is in doubt.
    """
    wrapped = np.asarray(wrapped)
    phase = wrapped[0]
    residual = np.zeros_like(phase)
    for level in range(1, len(counts)):  # a handful of levels, each vectorised over pixels
        predicted = phase * counts[level] / counts[level - 1]
        phase = wrapped[level] + 2 * np.pi * np.round((predicted - wrapped[level]) / (2 * np.pi))
        residual = np.maximum(residual, np.abs(predicted - phase))
    return phase, residual
