"""Decode rate of the real Tello recording through H264Reassembler + H264Decoder (BGR output).

Feeds the 1082 UDP payloads of ``tello_video/test_packets.lp32`` (TELLONAV_TESTDATA, default
../shared/data) and reports the median per-picture time (reassembly + decode + BGR conversion) and fps
over several runs. Target: >= 100 fps.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

from tellonav.tello.video import H264Decoder, H264Reassembler
from tellonav.testdata import split_lp32, testdata_dir

REPO = Path(__file__).resolve().parents[1]
RUNS = 7


def main() -> int:
    path = testdata_dir() / "tello_video" / "test_packets.lp32"
    if not path.is_file():
        print(f"bench_decode: skipped, {path} not found (set TELLONAV_TESTDATA)")
        return 0
    packets = split_lp32(path.read_bytes())

    per_picture_ms: list[float] = []
    run_fps: list[float] = []
    for _ in range(RUNS):
        r, d = H264Reassembler(), H264Decoder()
        pictures = units = 0
        t_run = time.perf_counter()
        for k, p in enumerate(packets):
            t0 = time.perf_counter()
            new_units = r.feed(p, k)
            units += len(new_units)
            frames = [f for u in new_units for f in d.decode(u)]
            if frames:
                per_picture_ms.append((time.perf_counter() - t0) * 1e3 / len(frames))
                pictures += len(frames)
        elapsed = time.perf_counter() - t_run
        run_fps.append(pictures / elapsed)
    fps = statistics.median(run_fps)
    print(f"bench_decode: {len(packets)} payloads -> {pictures} pictures 960x720 BGR per run, {RUNS} runs")
    ms = statistics.median(per_picture_ms)
    print(f"  median per-picture time (feed of its last datagram + decode + BGR): {ms:.2f} ms")
    print(f"  median throughput: {fps:.0f} pictures/s (target >= 100); best run {max(run_fps):.0f}")
    print(f"  (the stream has {units} units for {pictures} pictures: FFmpeg shows none for 52 damaged ones)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
