"""The controller's figures: whole flights of the thesis courses as three processes (``tellonav fly``).

Prints, per flight (course 1 and 2, with and without the thesis's 1.5 s video latency, and course 1 at
1.5 s without the pose prediction):
- completed or not, the flight time (take-off to landed) and the time from aligning to marker 1 to the
  end marker's alignment, against the thesis's real flights (course 1 about 130-205 s, course 2 about
  170-180 s, from its motion-capture recordings), flown at its tolerances (Table 2);
- SLAM frame -> pose inside the service (the frame's receive stamp to the pose's publication, as each
  pose carries it), median and p99, and the frames it skipped for a newer one (its last health, issue 11);
- SLAM pose -> controller receipt over loopback zenoh (publication to receipt), median and p99;
- frame arrival (the SLAM service's receive stamp) -> the rc datagram it caused, median and p99;
- the ATE of the SLAM trajectory against the simulator's truth.

    python benchmarks/bench_control.py [--only thesis1] [--seeds 1]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tellonav.log.reader import open_log  # noqa: E402

THESIS_S = {"thesis1": "130-205", "thesis2": "170-180"}
CASES = [
    ("thesis1", 0.0, ()),
    ("thesis1", 1.5, ()),
    ("thesis1", 1.5, ("--no-prediction",)),
    ("thesis2", 0.0, ()),
    ("thesis2", 1.5, ()),
]


def fly(course: str, latency_s: float, extra: tuple[str, ...], seed: int, out: Path) -> dict[str, object]:
    cmd = [sys.executable, "-m", "tellonav.cli", "fly", "--course", str(REPO / f"config/courses/{course}.yaml"),
           "--address", "127.0.0.61", "--zenoh-port", "7491", "--video-latency-s", str(latency_s),
           "--seed", str(seed), "--log-dir", str(out), *extra]  # fmt: skip
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=900)
    text = proc.stdout + proc.stderr
    flight = re.search(r"flight time: ([\d.]+) s", text)
    summary = json.loads((out / "summary.json").read_text())
    transit, frame_to_rc, align = [], [], {}
    with open_log(out / "control.mcap") as log:
        for m in log.messages(["/control/timing", "/control/event"]):
            if m.topic == "/control/timing":
                p = m.payload
                transit.append((p["received_ns"] - p["published_ns"]) / 1e6)
                frame_to_rc.append((p["rc_sent_ns"] - p["frame_ns"]) / 1e6)
            elif m.payload["kind"] == "aligned":
                align.setdefault(m.payload["marker_id"], m.payload["stamp_ns"])
    frame_to_pose, skipped = [], 0
    with open_log(out / "slam.mcap") as log:
        for m in log.messages(["/slam/pose", "/slam/health"]):
            if m.topic == "/slam/pose":
                frame_to_pose.append(m.payload["latency_ms"])
            else:
                skipped = m.payload.get("frames_skipped", 0)
    ids = list(align)
    course_s = (align[ids[-1]] - align[ids[0]]) / 1e9 if len(ids) > 1 else float("nan")
    return {
        "completed": proc.returncode == 0,
        "flight_s": float(flight.group(1)) if flight else float("nan"),
        "course_s": course_s,
        "transit_ms": transit,
        "frame_to_pose_ms": frame_to_pose,
        "skipped": skipped,
        "frame_to_rc_ms": frame_to_rc,
        "ate_cm": 100 * summary["ate"]["rmse_m"] if "ate" in summary else float("nan"),
        "visited": re.search(r"visited: ([\d ]+)", text).group(1) if "visited:" in text else "",
    }


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", help="one course (thesis1 or thesis2)")
    ap.add_argument("--seeds", type=int, default=1, help="flights per case (seeds 1..N)")
    args = ap.parse_args()
    all_transit: list[float] = []
    all_rc: list[float] = []
    all_pose: list[float] = []
    all_skipped = 0
    print("course   latency  prediction  completed  flight s  marker 1 -> end s  thesis s   ATE cm")
    for course, latency, extra in CASES:
        if args.only and course != args.only:
            continue
        for seed in range(1, args.seeds + 1):
            with tempfile.TemporaryDirectory() as tmp:
                r = fly(course, latency, extra, seed, Path(tmp))
            all_transit += r["transit_ms"]  # type: ignore[arg-type]
            all_rc += r["frame_to_rc_ms"]  # type: ignore[arg-type]
            all_pose += r["frame_to_pose_ms"]  # type: ignore[arg-type]
            all_skipped += r["skipped"]  # type: ignore[operator]
            pred = "off" if "--no-prediction" in extra else "on"
            print(
                f"{course:8s} {latency:5.1f} s  {pred:10s}  {'yes' if r['completed'] else 'NO':9s}  "
                f"{r['flight_s']:8.1f}  {r['course_s']:17.1f}  {THESIS_S[course]:8s}  {r['ate_cm']:6.1f}"
                f"   visited {r['visited']}",
                flush=True,
            )
            print(
                f"           frame -> pose (service): median {pct(r['frame_to_pose_ms'], 50):.1f} ms, p99 "  # type: ignore[arg-type]
                f"{pct(r['frame_to_pose_ms'], 99):.1f} ms over {len(r['frame_to_pose_ms'])} poses, "  # type: ignore[arg-type]
                f"{r['skipped']} frames skipped",
                flush=True,
            )
            print(
                f"           pose -> controller: median {pct(r['transit_ms'], 50):.2f} ms, p99 "  # type: ignore[arg-type]
                f"{pct(r['transit_ms'], 99):.2f} ms; frame -> rc: median {pct(r['frame_to_rc_ms'], 50):.1f} ms, "  # type: ignore[arg-type]
                f"p99 {pct(r['frame_to_rc_ms'], 99):.1f} ms over {len(r['transit_ms'])} poses",  # type: ignore[arg-type]
                flush=True,
            )
    print(
        f"all flights: frame -> pose (service) median {pct(all_pose, 50):.1f} ms p99 {pct(all_pose, 99):.1f} ms, "
        f"{all_skipped} frames skipped; pose -> controller median {pct(all_transit, 50):.2f} ms "
        f"p99 {pct(all_transit, 99):.2f} ms; "
        f"frame -> rc median {pct(all_rc, 50):.1f} ms p99 {pct(all_rc, 99):.1f} ms"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
