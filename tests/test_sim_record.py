"""``tellonav sim record``: reproducible for a seed, and its video decodes to every rendered 960x720 frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import run_tellonav

from tellonav.course import load_course
from tellonav.log import open_log
from tellonav.messages import AccessUnit, CommandOutcome, GroundTruth
from tellonav.sim.drone import DroneConfig
from tellonav.sim.flightplan import load_flight_plan
from tellonav.sim.scripted import FrameEvent, ScriptedFlight

SHORT_PATH = """\
format: tellonav-path/1
speed_mps: 0.3
waypoints:
  - {position_m: [0.0, -1.0, 0.4], yaw_deg: 80}
"""


def _sim_record(repo: Path, path_file: Path, out: Path, seed: int) -> None:
    res = run_tellonav(
        "sim", "record", "--course", repo / "config/courses/rect13.yaml", "--path", path_file,
        "--camera", repo / "config/cameras/tello.yaml", "--out", out, "--seed", str(seed), timeout_s=300,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "x real time" in res.stdout


def _content(path: Path) -> list[tuple[str, int, object]]:
    out: list[tuple[str, int, object]] = []
    with open_log(path) as r:
        for m in r.messages():
            p = m.payload
            if isinstance(p, GroundTruth):
                p = (p.stamp_ns, p.world_T_body.t.tobytes(), p.world_T_body.R.tobytes())
            elif not isinstance(p, AccessUnit | dict) and hasattr(p, "SerializeToString"):
                p = p.SerializeToString()
            out.append((m.topic, m.log_time_ns, p))
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    repo = Path(__file__).resolve().parents[1]
    d = tmp_path_factory.mktemp("simrec")
    path_file = d / "short.yaml"
    path_file.write_text(SHORT_PATH)
    a, b = d / "a.mcap", d / "b.mcap"
    _sim_record(repo, path_file, a, seed=11)
    _sim_record(repo, path_file, b, seed=11)
    return path_file, a, b


def test_same_seed_gives_identical_messages(recorded: tuple[Path, Path, Path]) -> None:
    _, a, b = recorded
    ca, cb = _content(a), _content(b)
    assert len(ca) > 1000
    assert ca == cb


def test_video_decodes_to_every_frame_at_960x720(recorded: tuple[Path, Path, Path]) -> None:
    import av

    path_file, a, _ = recorded
    repo = Path(__file__).resolve().parents[1]
    # The frames the flight should have: one per 30 fps tick after streamon, from the same scripted flight.
    flight = ScriptedFlight(
        load_course(repo / "config/courses/rect13.yaml"), load_flight_plan(path_file), DroneConfig(seed=11)
    )
    expected = [e.stamp_ns for e in flight.events() if isinstance(e, FrameEvent)]
    assert len(expected) > 250  # ~10 s of flight: take-off, one waypoint, landing
    codec = av.CodecContext.create("h264", "r")
    sizes = []
    with open_log(a) as r:
        units = [m for m in r.messages(topics="/tello/video")]
        for m in units:
            for frame in codec.decode(av.Packet(m.payload.data)):
                sizes.append((frame.width, frame.height))
        for frame in codec.decode(None):
            sizes.append((frame.width, frame.height))
        s = r.summary()
        states = [m.payload for m in r.messages(topics="/tello/state")]
        commands = [m.payload for m in r.messages(topics="/tello/commands")]
        truth = [m.payload for m in r.messages(topics="/sim/ground_truth")]
        meta = r.metadata()["tellonav.run"]
    assert [m.log_time_ns for m in units] == expected
    assert units[0].payload.keyframe and sum(m.payload.keyframe for m in units) == -(-len(units) // 30)
    assert len(sizes) == len(expected)
    assert set(sizes) == {(960, 720)}
    # state was formatted by the simulator and parsed by the driver: every packet parsed, 10 Hz
    assert s.count("/tello/state") == s.count("/tello/state_raw") == len(states) > 90
    assert np.allclose(np.diff([st.stamp_ns for st in states]), 100_000_000)
    assert max(st.height_m for st in states) > 0.3
    done = {c.command: c for c in commands if not c.command.startswith("rc ")}
    assert {"command", "streamon", "takeoff", "land"} <= set(done)
    assert all(done[k].outcome is CommandOutcome.OK for k in ("command", "streamon", "takeoff", "land"))
    rc = [c for c in commands if c.command.startswith("rc ")]
    assert rc and all(c.outcome is CommandOutcome.NO_REPLY_EXPECTED for c in rc)
    # the drone flew where the path said, then landed on the floor
    end = truth[-1].world_T_body.t
    assert abs(end[0]) < 0.1 and abs(end[1] + 1.0) < 0.1 and end[2] == pytest.approx(0.0, abs=1e-6)
    assert meta["seed"] == "11" and meta["source"] == "tellonav sim record"
