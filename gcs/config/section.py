"""Typed reads from one TOML table (:class:`_Section`): each read names its dotted key in
its error, and the keys read are tracked so an unknown one is named too."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from gcs.errors import ConfigError, describe

_MISSING = object()


class _Section:
    """Typed reads from one TOML table, tracking the dotted key for messages and unknown keys."""

    def __init__(self, data: Mapping[str, Any], prefix: str) -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{prefix}: expected a table, got {describe(data)}")
        self.data = data
        self.prefix = prefix
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def _get(self, name: str, default: Any) -> Any:
        self.used.add(name)
        if name in self.data:
            return self.data[name]
        if default is _MISSING:
            raise ConfigError(f"{self.key(name)}: expected a value, got nothing (the key is missing)")
        return default

    def number(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
    ) -> float:
        v = self._get(name, default)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ConfigError(f"{self.key(name)}: expected a number, got {describe(v)}")
        v = float(v)
        if not math.isfinite(v):
            raise ConfigError(f"{self.key(name)}: expected a finite number, got {describe(v)}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise ConfigError(
                f"{self.key(name)}: expected a number {'>' if lo_open else '>='} {lo:g}, got {v:g}"
            )
        if hi is not None and v > hi:
            raise ConfigError(f"{self.key(name)}: expected a number <= {hi:g}, got {v:g}")
        return v

    def integer(
        self, name: str, default: Any = _MISSING, *, lo: int | None = None, hi: int | None = None
    ) -> int:
        v = self._get(name, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{self.key(name)}: expected an integer, got {describe(v)}")
        if lo is not None and v < lo:
            raise ConfigError(f"{self.key(name)}: expected an integer >= {lo}, got {v}")
        if hi is not None and v > hi:
            raise ConfigError(f"{self.key(name)}: expected an integer <= {hi}, got {v}")
        return v

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        v = self._get(name, default)
        if not isinstance(v, bool):
            raise ConfigError(f"{self.key(name)}: expected true or false, got {describe(v)}")
        return v

    def string(self, name: str, default: Any = _MISSING, *, choices: tuple[str, ...] | None = None) -> str:
        v = self._get(name, default)
        if not isinstance(v, str):
            raise ConfigError(f"{self.key(name)}: expected a string, got {describe(v)}")
        if choices is not None and v not in choices:
            raise ConfigError(
                f"{self.key(name)}: expected one of {', '.join(repr(c) for c in choices)}, got {v!r}"
            )
        return v

    def vector(self, name: str, length: int | None, default: Any = _MISSING) -> tuple[float, ...]:
        v = self._get(name, default)
        if v is None:
            return ()
        what = f"a list of {length} numbers" if length else "a list of numbers"
        if not isinstance(v, list | tuple) or (length is not None and len(v) != length):
            raise ConfigError(f"{self.key(name)}: expected {what}, got {describe(v)}")
        for k, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(float(x)):
                raise ConfigError(f"{self.key(name)}[{k}]: expected a finite number, got {describe(x)}")
        return tuple(float(x) for x in v)

    def table(self, name: str, required: bool = False) -> _Section:
        v = self._get(name, _MISSING if required else {})
        return _Section(v, self.key(name))

    def check_unknown(self) -> None:
        extra = sorted(set(self.data) - self.used)
        if extra:
            raise ConfigError(
                f"{self.key(extra[0])}: expected one of the known keys "
                f"({', '.join(sorted(self.used))}), got an unknown key"
            )
