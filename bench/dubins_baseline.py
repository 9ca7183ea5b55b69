"""A straightforward pure-Python Dubins solver of all six words: the baseline the benchmarks
time ours against. Written from the textbook formulas in normalised coordinates
(distance over radius, both headings measured from the line between the two poses), one
function per word, each computing its own trigonometry, as a first implementation would.
Independent of gcs.planning.dubins; bench_core checks that the two agree on random queries.
"""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def _mod(x: float) -> float:
    return x % TWO_PI


def lsl(a: float, b: float, d: float) -> tuple[float, float, float] | None:
    p2 = 2.0 + d * d - 2.0 * math.cos(a - b) + 2.0 * d * (math.sin(a) - math.sin(b))
    if p2 < 0.0:
        return None
    tmp = math.atan2(math.cos(b) - math.cos(a), d + math.sin(a) - math.sin(b))
    return _mod(tmp - a), math.sqrt(p2), _mod(b - tmp)


def rsr(a: float, b: float, d: float) -> tuple[float, float, float] | None:
    p2 = 2.0 + d * d - 2.0 * math.cos(a - b) + 2.0 * d * (math.sin(b) - math.sin(a))
    if p2 < 0.0:
        return None
    tmp = math.atan2(math.cos(a) - math.cos(b), d - math.sin(a) + math.sin(b))
    return _mod(a - tmp), math.sqrt(p2), _mod(tmp - b)


def lsr(a: float, b: float, d: float) -> tuple[float, float, float] | None:
    p2 = -2.0 + d * d + 2.0 * math.cos(a - b) + 2.0 * d * (math.sin(a) + math.sin(b))
    if p2 < 0.0:
        return None
    p = math.sqrt(p2)
    tmp = math.atan2(-math.cos(a) - math.cos(b), d + math.sin(a) + math.sin(b)) - math.atan2(-2.0, p)
    return _mod(tmp - a), p, _mod(tmp - b)


def rsl(a: float, b: float, d: float) -> tuple[float, float, float] | None:
    p2 = -2.0 + d * d + 2.0 * math.cos(a - b) - 2.0 * d * (math.sin(a) + math.sin(b))
    if p2 < 0.0:
        return None
    p = math.sqrt(p2)
    tmp = math.atan2(math.cos(a) + math.cos(b), d - math.sin(a) - math.sin(b)) - math.atan2(2.0, p)
    return _mod(a - tmp), p, _mod(b - tmp)


def rlr(a: float, b: float, d: float) -> tuple[float, float, float] | None:
    c = (6.0 - d * d + 2.0 * math.cos(a - b) + 2.0 * d * (math.sin(a) - math.sin(b))) / 8.0
    if abs(c) > 1.0:
        return None
    p = _mod(TWO_PI - math.acos(c))
    t = _mod(a - math.atan2(math.cos(a) - math.cos(b), d - math.sin(a) + math.sin(b)) + p / 2.0)
    return t, p, _mod(a - b - t + p)


def lrl(a: float, b: float, d: float) -> tuple[float, float, float] | None:
    c = (6.0 - d * d + 2.0 * math.cos(a - b) + 2.0 * d * (math.sin(b) - math.sin(a))) / 8.0
    if abs(c) > 1.0:
        return None
    p = _mod(TWO_PI - math.acos(c))
    t = _mod(-a + math.atan2(-math.cos(a) + math.cos(b), d + math.sin(a) - math.sin(b)) + p / 2.0)
    return t, p, _mod(b - a - t + p)


WORDS = {"LSL": lsl, "RSR": rsr, "LSR": lsr, "RSL": rsl, "RLR": rlr, "LRL": lrl}


def shortest(
    start: tuple[float, float, float], goal: tuple[float, float, float], r: float
) -> tuple[str, float]:
    """The shortest word and its length (metres)."""
    dx, dy = goal[0] - start[0], goal[1] - start[1]
    d = math.hypot(dx, dy) / r
    phi = math.atan2(dy, dx)
    a, b = _mod(start[2] - phi), _mod(goal[2] - phi)
    best, word = math.inf, ""
    for name, fn in WORDS.items():
        seg = fn(a, b, d)
        if seg is not None and sum(seg) < best:
            best, word = sum(seg), name
    return word, best * r
