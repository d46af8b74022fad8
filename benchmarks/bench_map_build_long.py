"""`tellonav map build` on a 10-minute, 30 fps simulated flight (the loop16 course flown again and again).

    .venv/bin/python benchmarks/bench_map_build_long.py [--minutes 10] [--method batch]

Target: under 3 minutes for the whole build (decode, detect, iSAM2, batch LM, writing the map and TUM).
The flight is recorded once by ``tellonav sim record`` into benchmarks/.cache (several minutes).
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
CACHE = REPO / "benchmarks" / ".cache"


def long_path(minutes: float) -> Path:
    """loop16's waypoints repeated until the flight lasts ``minutes`` (at its ~71 s per lap)."""
    base = yaml.safe_load((REPO / "config/paths/loop16.yaml").read_text())
    laps = max(1, math.ceil(minutes * 60 / 71))
    plan = dict(base)
    plan["waypoints"] = base["waypoints"] * laps
    out = CACHE / f"loop16-x{laps}.yaml"
    CACHE.mkdir(parents=True, exist_ok=True)
    out.write_text(yaml.safe_dump(plan, sort_keys=False))
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--method", default="batch")
    args = ap.parse_args()
    path = long_path(args.minutes)
    log = CACHE / f"{path.stem}-seed1.mcap"
    if not log.exists():
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "tellonav.cli", "sim", "record", "--course", "config/courses/loop16.yaml",
                        "--path", str(path), "--seed", "1", "--out", str(log), "--quiet",
                        # a real Tello flies ~13 min on a full battery; the simulator's default is 10
                        "--battery", "100", "--flight-minutes", "13"], check=True, cwd=REPO)
        print(f"recorded {log.name} in {time.perf_counter() - t0:.0f} s")
    out_map, out_tum = CACHE / "long-map.yaml", CACHE / "long.tum"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "tellonav.cli", "map", "build", str(log), "--camera",
                    "config/cameras/tello.yaml", "--method", args.method, "--map", str(out_map),
                    "--trajectory", str(out_tum), "--quiet"], check=True, cwd=REPO)
    elapsed = time.perf_counter() - t0
    lines = out_tum.read_text().splitlines()
    stamps = [float(line.split()[0]) for line in lines]
    span = stamps[-1] - stamps[0] if stamps else 0.0
    print(f"map build --method {args.method}: {elapsed:.1f} s for a {span / 60:.1f}-minute flight "
          f"({len(lines)} localised frames); target < 180 s: {'met' if elapsed < 180 else 'MISSED'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
