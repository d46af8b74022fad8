"""Reading YAML configuration into validated frozen dataclasses.

Every error names the file, the line and the field, e.g.
``config/courses/c1.yaml:14: markers[2].size_m: must be > 0, got -0.1``.
This module is the edge that touches files; the dataclasses it fills are plain values.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import yaml

from tellonav.errors import ConfigError

T = TypeVar("T")


class _LineDict(dict):
    lines: dict[Any, int]
    line: int


class _LineList(list):
    lines: list[int]
    line: int


class _Loader(yaml.SafeLoader):
    """A SafeLoader that remembers the line of every mapping key and list item."""


def _construct_mapping(loader: _Loader, node: yaml.MappingNode) -> _LineDict:
    d = _LineDict()
    d.lines = {}
    d.line = node.start_mark.line + 1
    loader.flatten_mapping(node)
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        d[key] = loader.construct_object(value_node, deep=True)
        d.lines[key] = key_node.start_mark.line + 1
    return d


def _construct_sequence(loader: _Loader, node: yaml.SequenceNode) -> _LineList:
    lst = _LineList(loader.construct_object(child, deep=True) for child in node.value)
    lst.lines = [child.start_mark.line + 1 for child in node.value]
    lst.line = node.start_mark.line + 1
    return lst


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG, _construct_sequence)


def read_yaml_text(text: str, source: str) -> Any:
    try:
        return yaml.load(text, Loader=_Loader)  # _Loader derives from SafeLoader
    except yaml.MarkedYAMLError as e:
        line = e.problem_mark.line + 1 if e.problem_mark else 0
        raise ConfigError(f"{source}:{line}: not valid YAML: {e.problem}") from e
    except yaml.YAMLError as e:
        raise ConfigError(f"{source}: not valid YAML: {e}") from e


def read_yaml(path: str | Path) -> Any:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"{p}: cannot read: {e.strerror or e}") from e
    # OpenCV FileStorage files start with a YAML 1.0 directive PyYAML refuses, and use !!opencv-matrix.
    if text.startswith("%YAML"):
        text = text.split("\n", 1)[1] if "\n" in text else ""
        text = text.replace("!!opencv-matrix", "")
    if text.lstrip().startswith("---"):
        text = text.lstrip()[3:]
    return read_yaml_text(text, str(p))


class Fields:
    """Typed, located access to one mapping of a config file."""

    def __init__(self, data: Any, source: str, where: str = "", line: int | None = None) -> None:
        self.source = source
        self.where = where
        self.line = line if line is not None else getattr(data, "line", 0)
        if not isinstance(data, dict):
            self.fail(f"expected a mapping, got {type(data).__name__}")
        self.data: dict[Any, Any] = data

    # locating -----------------------------------------------------------------------------------
    def _path(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def _line_of(self, key: str) -> int:
        lines = getattr(self.data, "lines", {})
        return int(lines.get(key, self.line))

    def fail(self, message: str, key: str | None = None) -> None:
        field = self._path(key) if key is not None else (self.where or "(top level)")
        line = self._line_of(key) if key is not None else self.line
        raise ConfigError(f"{self.source}:{line}: {field}: {message}")

    def has(self, key: str) -> bool:
        return key in self.data

    # typed getters ------------------------------------------------------------------------------
    def get(self, key: str, convert: Callable[[Any], T], default: T | None = None, *, required: bool = True) -> T:
        if key not in self.data:
            if required and default is None:
                self.fail("required field is missing", key)
            return default  # type: ignore[return-value]
        try:
            return convert(self.data[key])
        except ConfigError:
            raise
        except (TypeError, ValueError) as e:
            self.fail(f"{e} (got {self.data[key]!r})", key)
            raise  # unreachable

    def str(self, key: str, default: str | None = None) -> str:
        return self.get(key, _as_str, default)

    def float(self, key: str, default: float | None = None, *, positive: bool = False) -> float:
        v = self.get(key, _as_float, default)
        if positive and not v > 0:
            self.fail(f"must be > 0, got {v}", key)
        return v

    def int(self, key: str, default: int | None = None) -> int:
        return self.get(key, _as_int, default)

    def bool(self, key: str, default: bool | None = None) -> bool:
        return self.get(key, _as_bool, default)

    def floats(self, key: str, n: int | None = None, default: list[float] | None = None) -> list[float]:
        v = self.get(key, _as_float_list, default)
        if n is not None and len(v) != n:
            self.fail(f"expected {n} numbers, got {len(v)}", key)
        return v

    def sub(self, key: str, default: dict | None = None) -> Fields:
        if key not in self.data:
            if default is None:
                self.fail("required section is missing", key)
            return Fields(default, self.source, self._path(key), self._line_of(key))
        return Fields(self.data[key], self.source, self._path(key), self._line_of(key))

    def items(self, key: str, *, required: bool = True) -> Iterator[Fields]:
        if key not in self.data:
            if required:
                self.fail("required list is missing", key)
            return
        seq = self.data[key]
        if not isinstance(seq, list):
            self.fail(f"expected a list, got {type(seq).__name__}", key)
        lines = getattr(seq, "lines", [self._line_of(key)] * len(seq))
        for i, item in enumerate(seq):
            yield Fields(item, self.source, f"{self._path(key)}[{i}]", lines[i])

    def matrix(self, key: str, rows: int, cols: int) -> list[list[float]]:
        """A matrix as a flat list, a list of rows, or an OpenCV/ROS ``{rows, cols, data}`` mapping."""
        raw = self.data.get(key)
        if raw is None:
            self.fail("required field is missing", key)
        if isinstance(raw, dict):
            sub = Fields(raw, self.source, self._path(key), self._line_of(key))
            flat = sub.floats("data")
        elif isinstance(raw, list) and raw and all(isinstance(r, list) for r in raw):
            flat = [x for r in raw for x in _as_float_list(r)]
        else:
            flat = self.floats(key)
        if len(flat) != rows * cols:
            self.fail(f"expected {rows}x{cols} = {rows * cols} numbers, got {len(flat)}", key)
        return [flat[r * cols : (r + 1) * cols] for r in range(rows)]


def _as_str(v: Any) -> str:
    if not isinstance(v, str):
        raise TypeError("expected text")
    return v


def _as_float(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError("expected a number")
    f = float(v)
    if not math.isfinite(f):
        raise ValueError("expected a finite number")
    return f


def _as_int(v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError("expected a whole number")
    return int(v)


def _as_bool(v: Any) -> bool:
    if not isinstance(v, bool):
        raise TypeError("expected true or false")
    return v


def _as_float_list(v: Any) -> list[float]:
    if not isinstance(v, list):
        raise TypeError("expected a list of numbers")
    return [_as_float(x) for x in v]
