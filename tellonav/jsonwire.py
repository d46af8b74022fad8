"""The JSON of tellonav's zenoh messages (the SLAM service's :mod:`slam.wire`, the controller's
:mod:`control.wire`): compact UTF-8 JSON objects that name their ``schema`` and ``version``, with no NaN
or infinity (a number that is not finite goes as ``null``), and poses as ``{position_m, orientation_xyzw}``.
A reader checks the schema and refuses a version it does not know."""

from __future__ import annotations

import json
import math
from enum import Enum
from typing import Any

from tellonav.errors import DecodeError
from tellonav.geometry import Transform


def finite(v: float | None) -> float | None:
    """``v`` as a float, or None (JSON ``null``) when it is None, NaN or infinite."""
    return None if v is None or not math.isfinite(v) else float(v)


def pose_json(pose: Transform) -> dict[str, list[float]]:
    """``{"position_m": [x, y, z], "orientation_xyzw": [x, y, z, w]}``."""
    return {"position_m": [float(v) for v in pose.t], "orientation_xyzw": [float(v) for v in pose.quat_xyzw()]}


def fields(obj: object, spec: str) -> dict[str, Any]:
    """The JSON object of the attributes of ``obj`` that ``spec`` names, in its order: ``"a b key=attr"``
    (``key=attr``: attribute ``attr`` under ``key``); an Enum by its value, anything else as it is."""
    out: dict[str, Any] = {}
    for item in spec.split():
        key, _, attr = item.partition("=")
        value = getattr(obj, attr or key)
        out[key] = value.value if isinstance(value, Enum) else value
    return out


def dump(obj: dict[str, Any]) -> bytes:
    """One message's bytes: compact JSON; a NaN or infinity left in ``obj`` is a ValueError, not sent."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def load(data: bytes, schema: str, version: int) -> dict[str, Any]:
    """The JSON object of a ``schema`` message of ``version``; DecodeError if it is not one."""
    try:
        obj = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DecodeError(f"{schema}: not JSON: {e}") from e
    if not isinstance(obj, dict) or obj.get("schema") != schema:
        got = obj.get("schema") if isinstance(obj, dict) else type(obj).__name__
        raise DecodeError(f"expected schema {schema!r}, got {got!r}")
    if obj.get("version") != version:
        raise DecodeError(f"{schema}: unsupported version {obj.get('version')!r} (this reader knows {version})")
    return obj
