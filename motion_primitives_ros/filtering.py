"""Zero-phase low-pass filtering of sampled trajectories (paper §3.B post-processing).

The paper smooths TP-GMM output with a 3 Hz low-pass filter applied forwards and
backwards, so the result has no phase lag (the movement is not delayed) and the
magnitude response is the square of the filter's. Here: a Butterworth filter of order
``order`` in second-order sections (``scipy.signal.butter(..., output="sos")``) run by
``scipy.signal.sosfiltfilt`` with odd extension at both ends, which keeps the end values
and end slopes of the signal. The effective response is |H(f)|², −6 dB at the cutoff.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from .trajectory import TrajectoryError


def low_pass(t: np.ndarray, values: np.ndarray, cutoff_hz: float = 3.0, order: int = 2) -> np.ndarray:
    """Zero-phase Butterworth low-pass of ``values`` (N, ...) sampled at times ``t`` (N,).

    The sample rate is 1 / median(Δt). A cutoff at or above the Nyquist frequency leaves
    the signal unchanged (there is nothing to remove). Returns a new array.
    """
    t = np.asarray(t, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or values.shape[:1] != t.shape:
        raise TrajectoryError(f"values: expected {t.size} samples along the first axis, got shape {values.shape}")
    if not (np.isfinite(cutoff_hz) and cutoff_hz > 0):
        raise TrajectoryError(f"cutoff_hz: expected a positive frequency, got {cutoff_hz!r}")
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= 8:
        raise TrajectoryError(f"order: expected an integer from 1 to 8, got {order!r}")
    period = float(np.median(np.diff(t)))
    if not period > 0:
        raise TrajectoryError("t: times must be strictly increasing")
    nyquist = 0.5 / period
    if cutoff_hz >= nyquist:
        return np.array(values)
    sections = signal.butter(order, cutoff_hz, btype="low", output="sos", fs=1.0 / period)
    default_padding = 3 * (2 * len(sections) + 1 - min(int(np.sum(sections[:, 2] == 0)), int(np.sum(sections[:, 5] == 0))))
    return signal.sosfiltfilt(sections, values, axis=0, padlen=min(default_padding, t.size - 1))
