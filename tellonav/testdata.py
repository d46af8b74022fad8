"""The real third-party data the tests and benchmarks read (photos, detections, Tello recordings): where it
is (``TELLONAV_TESTDATA``, default ``../shared/data`` beside the repository) and how the Tello's captured
video datagrams read (``.lp32``: each UDP payload after its length, a big-endian uint32). Pure but for
:func:`testdata_dir`'s look at the environment."""

from __future__ import annotations

import os
import struct
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def testdata_dir() -> Path:
    """``$TELLONAV_TESTDATA``, or ``../shared/data`` beside the repository (it may not exist)."""
    return Path(os.environ.get("TELLONAV_TESTDATA", REPO.parent / "shared" / "data"))


def split_lp32(data: bytes) -> list[bytes]:
    """The datagrams of an ``.lp32`` capture, in order."""
    out, i = [], 0
    while i < len(data):
        (n,) = struct.unpack_from(">I", data, i)
        out.append(data[i + 4 : i + 4 + n])
        i += 4 + n
    return out
