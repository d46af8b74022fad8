"""Flight-log figures: writer cost per message, reader throughput, reading/recovering a killed log, and
``sim record`` speed (scripted flight alone, and with rendering + H.264 encoding) as a real-time factor.

Run: ``.venv/bin/python benchmarks/bench_flightlog.py [--frames N]``. Prints medians of repeated runs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from tellonav.camera import load_camera
from tellonav.course import load_course
from tellonav.geometry import Transform
from tellonav.log import FlightLogWriter, open_log, recover
from tellonav.messages import AccessUnit, GroundTruth, TelloState
from tellonav.sim.flightplan import load_flight_plan
from tellonav.sim.scripted import FrameEvent, ScriptedFlight

REPO = Path(__file__).resolve().parents[1]


def _flight_messages(seconds: int, rng: np.random.Generator) -> list[tuple[str, object]]:
    """A live-like mix: 30 fps video (~10 KB, 35 KB keyframes each second), 10 Hz state, 30 Hz truth."""
    out: list[tuple[str, object]] = []
    # incompressible like real H.264: every frame different bytes
    pool = bytes(rng.integers(0, 256, 2_000_000, dtype=np.uint8))
    for k in range(seconds * 30):
        stamp = k * 33_333_333
        size = 35_000 if k % 30 == 0 else 10_000
        start = (k * 7_919) % (len(pool) - size)
        nal = b"\x00\x00\x00\x01\x65" if k % 30 == 0 else b"\x00\x00\x00\x01\x41"
        out.append(("video", AccessUnit(stamp, nal + pool[start : start + size], k % 30 == 0)))
        out.append(("truth", GroundTruth(stamp, Transform.from_rpy(0.01, 0.02, k * 0.001, [k * 0.001, 0.0, 0.4]))))
        if k % 3 == 0:
            s = TelloState(stamp, "2.0", roll_rad=0.0, pitch_rad=0.01, yaw_rad=0.5, velocity_mps=(0.3, 0.0, 0.0),
                           accel_mps2=(0.0, 0.0, 9.81), tof_m=0.4, height_m=0.4, baro_m=148.0, battery_frac=0.8,
                           flight_time_s=k / 30, temp_low_c=50.0, temp_high_c=53.0)  # fmt: skip
            out.append(("state", s))
    return out


def bench_writer_reader(tmp: Path, seconds: int, repeats: int) -> None:
    msgs = _flight_messages(seconds, np.random.default_rng(0))
    n_log_messages = sum(2 if kind in ("state", "truth") else 1 for kind, _ in msgs)
    write_s, read_s = [], []
    path = tmp / "bench.mcap"
    for _ in range(repeats):
        t0 = time.perf_counter()
        with FlightLogWriter.open(path) as w:
            for kind, m in msgs:
                if kind == "video":
                    w.on_access_unit(m)  # type: ignore[arg-type]
                elif kind == "truth":
                    w.on_ground_truth(m)  # type: ignore[arg-type]
                else:
                    w.on_state(m.stamp_ns, b"pitch:0;roll:0;yaw:0;", m)  # type: ignore[attr-defined]
        write_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        with open_log(path) as r:
            n = sum(1 for _ in r.messages())
        read_s.append(time.perf_counter() - t0)
        assert n == n_log_messages
    size_mb = path.stat().st_size / 1e6
    w, r = statistics.median(write_s), statistics.median(read_s)
    print(
        f"writer: {seconds} s of flight ({n_log_messages} messages, {size_mb:.1f} MB): {w:.3f} s "
        f"= {w / n_log_messages * 1e6:.1f} us/message, {seconds / w:.0f}x real time"
    )
    print(f"reader (typed, log-time order): {r:.3f} s = {n_log_messages / r:.0f} messages/s")

    # a killed writer: the file cut at 70 %, read by the linear fallback and recovered
    data = path.read_bytes()
    cut = tmp / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    scan_s, rec_s = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        with open_log(cut) as rr:
            s = rr.summary()
        scan_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        recover(cut, tmp / "fixed.mcap")
        rec_s.append(time.perf_counter() - t0)
    print(
        f"killed log (cut at 70 %): summary {statistics.median(scan_s):.3f} s, {s.recovered_messages} of "
        f"{n_log_messages} messages readable ({s.recovered_messages / n_log_messages * 100:.1f} %); "
        f"recover {statistics.median(rec_s):.3f} s"
    )


def bench_sim_record(frames: int) -> None:
    from tellonav.sim.encode import H264Encoder
    from tellonav.sim.render import Renderer, RenderOptions

    course = load_course(REPO / "config/courses/rect13.yaml")
    plan = load_flight_plan(REPO / "config/paths/rect13.yaml")
    camera = load_camera(REPO / "config/cameras/tello.yaml")
    t0 = time.perf_counter()
    events = list(ScriptedFlight(course, plan).events())
    t_flight = time.perf_counter() - t0
    frame_events = [e for e in events if isinstance(e, FrameEvent)]
    sim_s = frame_events[-1].stamp_ns / 1e9
    print(
        f"scripted flight thesis2 (physics + protocol + state text, no video): {sim_s:.1f} s simulated in "
        f"{t_flight:.2f} s = {sim_s / t_flight:.0f}x real time"
    )
    # render + encode the airborne middle of the flight
    mid = frame_events[len(frame_events) // 3 : len(frame_events) // 3 + frames]
    for scale in (4, 2):
        renderer = Renderer(course, camera, RenderOptions(background_scale=scale))
        encoder = H264Encoder(960, 720, 30, 30)
        rng = np.random.default_rng(0)
        render_ms, encode_ms = [], []
        cpu0 = time.process_time()
        for e in mid:
            t0 = time.perf_counter()
            img = renderer.render(e.world_T_body * camera.body_T_cam, rng)
            t1 = time.perf_counter()
            encoder.encode(img)
            t2 = time.perf_counter()
            render_ms.append((t1 - t0) * 1e3)
            encode_ms.append((t2 - t1) * 1e3)
        cpu_ms = (time.process_time() - cpu0) / len(mid) * 1e3
        per_frame = statistics.median(render_ms) + statistics.median(encode_ms) + t_flight / len(frame_events) * 1e3
        print(
            f"sim record, background_scale {scale}: render {statistics.median(render_ms):.1f} ms + encode "
            f"{statistics.median(encode_ms):.1f} ms per 960x720 frame (median of {len(mid)}) -> "
            f"{1000 / 30 / per_frame:.2f}x real time at 30 fps (CPU {cpu_ms:.1f} ms/frame: "
            f"{1000 / 30 / cpu_ms:.2f}x on an idle core)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=int, default=60, help="simulated flight length for the writer figures")
    ap.add_argument("--frames", type=int, default=60, help="frames rendered for the sim record figure")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as d:
        bench_writer_reader(Path(d), args.seconds, args.repeats)
    bench_sim_record(args.frames)


if __name__ == "__main__":
    main()
