"""Throughput of ``parse_state`` on realistic SDK 1.3 and 2.0 state packets. Target: >= 50 000 /s."""

from __future__ import annotations

import statistics
import sys
import time

from tellonav.tello.state import parse_state

SDK13 = (
    b"pitch:-4;roll:7;yaw:-93;vgx:5;vgy:-3;vgz:2;templ:61;temph:64;tof:52;h:40;bat:76;baro:148.27;time:13;"
    b"agx:-71.00;agy:122.00;agz:-998.00;\r\n"
)
SDK20 = (
    b"mid:-1;x:0;y:0;z:0;mpry:0,0,0;pitch:3;roll:-1;yaw:0;vgx:0;vgy:0;vgz:0;templ:50;temph:54;tof:10;h:0;"
    b"bat:51;baro:147.94;time:0;agx:54.00;agy:28.00;agz:-1004.00;\r\n"
)
N = 20_000
REPEATS = 5


def rate(packet: bytes) -> tuple[float, float]:
    runs = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for i in range(N):
            parse_state(packet, i)
        runs.append(N / (time.perf_counter() - t0))
    return statistics.median(runs), max(runs)


def main() -> int:
    print(f"bench_state_parser: {REPEATS} runs x {N} packets (target >= 50,000/s)")
    for name, packet in (("SDK 1.3", SDK13), ("SDK 2.0", SDK20)):
        median, best = rate(packet)
        print(f"  {name}: median {median:,.0f} packets/s ({1e6 / median:.1f} us each), best {best:,.0f}/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
