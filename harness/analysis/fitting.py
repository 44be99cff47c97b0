"""Minimisers for fitting a bench's unprinted parameters to a paper's numbers (numpy only: scipy is not a
dependency): golden-section search on an interval, a coarse grid before it, and Nelder-Mead's simplex.

Each takes the objective as a plain function and counts its evaluations; none keeps state between calls.
An objective that is NaN at a point (a run that never settled has no settling time) is taken as +inf there.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

#: 1 / golden ratio: the fraction of the bracket golden-section search keeps at each evaluation.
INVERSE_PHI = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class Minimum:
    """Where a search stopped: the point, the objective there and how many evaluations it took."""

    x: tuple[float, ...]
    value: float
    evaluations: int


def _finite(value: float) -> float:
    value = float(value)
    return math.inf if math.isnan(value) else value


def golden_section(objective: Callable[[float], float], low: float, high: float, *,
                   tolerance: float, max_evaluations: int = 60) -> Minimum:
    """The minimum of a unimodal ``objective`` on [low, high], to within ``tolerance`` of x.

    Each evaluation shrinks the bracket by INVERSE_PHI; the best point evaluated is returned (on a
    piecewise-constant objective, the bench's, the bracket's middle may be no better than its ends).
    """
    if not (high > low and tolerance > 0):
        raise ValueError(f"need low < high and tolerance > 0, got [{low}, {high}], {tolerance}")
    a, b = float(low), float(high)
    c, d = b - INVERSE_PHI * (b - a), a + INVERSE_PHI * (b - a)
    fc, fd = _finite(objective(c)), _finite(objective(d))
    evaluated = [(fc, c), (fd, d)]
    while b - a > tolerance and len(evaluated) < max_evaluations:
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - INVERSE_PHI * (b - a)
            fc = _finite(objective(c))
            evaluated.append((fc, c))
        else:
            a, c, fc = c, d, fd
            d = a + INVERSE_PHI * (b - a)
            fd = _finite(objective(d))
            evaluated.append((fd, d))
    value, x = min(evaluated)
    return Minimum((x,), value, len(evaluated))


def grid_then_golden(objective: Callable[[float], float], grid: Sequence[float], *,
                     tolerance: float, max_evaluations: int = 60) -> Minimum:
    """The grid's best point, refined by golden-section search between its two neighbours on the grid (a
    grid point at an end refines towards its one neighbour). The grid must be increasing."""
    points = np.asarray(grid, dtype=float)
    if points.size < 3 or np.any(np.diff(points) <= 0):
        raise ValueError("the grid needs at least 3 increasing points")
    values = [_finite(objective(x)) for x in points]
    best = int(np.argmin(values))
    low, high = points[max(best - 1, 0)], points[min(best + 1, points.size - 1)]
    refined = golden_section(objective, low, high, tolerance=tolerance, max_evaluations=max_evaluations)
    if refined.value < values[best]:
        return Minimum(refined.x, refined.value, points.size + refined.evaluations)
    return Minimum((float(points[best]),), values[best], points.size + refined.evaluations)


def nelder_mead(objective: Callable[[np.ndarray], float], start: Sequence[float], steps: Sequence[float], *,
                tolerance: float, max_evaluations: int = 200) -> Minimum:
    """Nelder and Mead's simplex (reflection 1, expansion 2, contraction 1/2, shrink 1/2) from ``start``,
    its first simplex ``start`` plus each of ``steps`` along its axis; it stops when every vertex is within
    ``tolerance`` of the best along every axis, or after ``max_evaluations``."""
    x0 = np.asarray(start, dtype=float)
    if x0.ndim != 1 or len(steps) != x0.size or not tolerance > 0:
        raise ValueError("start and steps must be equally long vectors and tolerance > 0")
    simplex = [x0] + [x0 + np.eye(x0.size)[i] * float(step) for i, step in enumerate(steps)]
    values = [_finite(objective(x)) for x in simplex]
    evaluations = len(simplex)
    while evaluations < max_evaluations:
        order = np.argsort(values, kind="stable")
        simplex = [simplex[i] for i in order]
        values = [values[i] for i in order]
        if np.max(np.abs(np.array(simplex[1:]) - simplex[0])) <= tolerance:
            break
        centroid = np.mean(simplex[:-1], axis=0)
        reflected = centroid + (centroid - simplex[-1])
        f_reflected = _finite(objective(reflected))
        evaluations += 1
        if f_reflected < values[0]:
            expanded = centroid + 2.0 * (centroid - simplex[-1])
            f_expanded = _finite(objective(expanded))
            evaluations += 1
            simplex[-1], values[-1] = (expanded, f_expanded) if f_expanded < f_reflected else (reflected, f_reflected)
            continue
        if f_reflected < values[-2]:
            simplex[-1], values[-1] = reflected, f_reflected
            continue
        outside = f_reflected < values[-1]
        contracted = centroid + (0.5 if outside else -0.5) * (centroid - simplex[-1])
        f_contracted = _finite(objective(contracted))
        evaluations += 1
        if f_contracted < min(f_reflected, values[-1]):
            simplex[-1], values[-1] = contracted, f_contracted
            continue
        for i in range(1, len(simplex)):
            simplex[i] = simplex[0] + 0.5 * (simplex[i] - simplex[0])
            values[i] = _finite(objective(simplex[i]))
            evaluations += 1
    best = int(np.argmin(values))
    return Minimum(tuple(float(v) for v in simplex[best]), values[best], evaluations)


def relative_least_squares(ours: Sequence[float], papers: Sequence[float]) -> float:
    """sum(((ours - paper) / paper)^2): the objective of a fit to a paper's table (every number weighted
    by its own size, so that a 0.4 rad/s overshoot counts as much as an 80 ms settling time); NaN (a score
    the run could not give) makes it NaN."""
    a, b = np.asarray(ours, dtype=float), np.asarray(papers, dtype=float)
    return float(np.sum(((a - b) / b) ** 2))
