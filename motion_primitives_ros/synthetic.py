"""Kinematic building blocks of human-like point-to-point movements (DESIGN §6).

A movement is minimum-jerk transport from start to goal (bell-shaped speed, at rest at
both ends) plus smooth bumps: a vertical lift and a sideways bow, each shaped like
``s^m (1 − s)^n`` (zero velocity at both ends) with its peak at a chosen phase; then
tracking noise. The dataset generator composes these per action and participant.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .trajectory import Trajectory

VERTICAL = np.array([0.0, 0.0, 1.0])


def minimum_jerk(phase: np.ndarray) -> np.ndarray:
    """Flash & Hogan's minimum-jerk position profile, 0 → 1 on phase ∈ [0, 1]."""
    return phase**3 * (10.0 - 15.0 * phase + 6.0 * phase**2)


def bump(phase: np.ndarray, peak: float = 0.5, order: float = 6.0) -> np.ndarray:
    """A smooth bump of height 1 at ``peak`` ∈ [1/3, 2/3], zero with zero slope at 0 and 1."""
    if not 1.0 / 3.0 <= peak <= 2.0 / 3.0:
        raise ValueError(f"peak: {peak!r} must lie in [1/3, 2/3] for zero end velocities")
    m, n = order * peak, order * (1.0 - peak)
    return phase**m * (1.0 - phase) ** n / (peak**m * (1.0 - peak) ** n)


def point_to_point(
    start: Sequence[float],
    goal: Sequence[float],
    duration: float,
    *,
    rate: float = 100.0,
    lift: float = 0.0,
    lift_peak: float = 0.5,
    bow: float = 0.0,
    bow_peak: float = 0.5,
    timing_skew: float = 0.0,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
    t0: float = 0.0,
) -> Trajectory:
    """One movement sampled at ``rate`` Hz.

    ``lift`` (m) raises the path vertically; ``bow`` (m) bends it sideways (horizontal,
    perpendicular to the transport direction); ``timing_skew`` ∈ (−0.5, 0.5) moves the
    speed peak later (positive) or earlier; ``noise`` is the standard deviation (m) of
    white tracking noise, kept off the first and last samples' mean.
    """
    start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    count = int(round(duration * rate)) + 1
    t = t0 + np.arange(count) / rate
    phase = (t - t0) / (t[-1] - t0)
    warped = phase ** (1.0 + timing_skew) if timing_skew else phase
    transport = minimum_jerk(warped)
    positions = start + np.outer(transport, goal - start)
    if start.size == 3:
        positions += lift * np.outer(bump(phase, lift_peak), VERTICAL)
        direction = (goal - start) * np.array([1.0, 1.0, 0.0])
        norm = np.linalg.norm(direction)
        if bow and norm > 0:
            sideways = np.array([-direction[1], direction[0], 0.0]) / norm
            positions += bow * np.outer(bump(phase, bow_peak), sideways)
    if noise:
        rng = np.random.default_rng() if rng is None else rng
        positions = positions + rng.normal(0.0, noise, positions.shape)
    return Trajectory(t, positions)
