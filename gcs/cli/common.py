"""Helpers every command group shares: number parsing, the spinner, the gain design, the exit code."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

from rich.console import Console

from gcs.errors import InputError

EXIT_USAGE = 2


def triple(text: str, field: str, count: int) -> tuple[float, ...]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != count or not all(math.isfinite(v) for v in values):
        names = {3: "X,Y,PSI_DEG or X,Y,R"}.get(count, f"{count} numbers")
        raise InputError(f"{field}: expected {count} finite comma-separated numbers ({names}), got {text!r}")
    return values


def spinner(console: Console, message: str):
    return console.status(message, spinner="dots")


def design_for(
    formation: Any, method: str, gain_max: float, formulation: str, use_cache: bool, err: Console
) -> Any:
    from gcs.formation.cache import cached_design
    from gcs.formation.gains import design

    with spinner(err, f"designing gains ({method}, {formation.n} agents)") as status:

        def say(msg: str) -> None:
            status.update(f"gains ({method}, {formation.n} agents): {msg}")

        if use_cache:
            return cached_design(formation, method, gain_max, formulation, on_status=say)
        return design(formation, method, gain_max, formulation, say)


def nonnegative(flag: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v >= 0.0):
            raise argparse.ArgumentTypeError(f"--{flag}: expected a number >= 0, got {text!r}")
        return v

    return parse


def fraction(flag: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        v = nonnegative(flag)(text)
        if v > 1.0:
            raise argparse.ArgumentTypeError(f"--{flag}: expected a fraction in [0, 1], got {text!r}")
        return v

    return parse
