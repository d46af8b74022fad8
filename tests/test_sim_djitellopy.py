"""The simulator, run as ``python -m tellonav.cli sim``, flown by djitellopy (a client nobody here wrote).

djitellopy binds ('', CONTROL_UDP_PORT) for its replies and sends commands to host:CONTROL_UDP_PORT.
On one machine the drone's command socket (127.0.0.2:P) and the client's (0.0.0.0:P) cannot share a
port number (Linux refuses a wildcard and a specific bind on one UDP port unless BOTH set SO_REUSEADDR,
and djitellopy does not). So the client script points djitellopy's documented class attributes at free
ports and sets the instance's ``address`` to the simulator's command port; everything else (replies to
the sender's port, state and video from the drone's own IP to the client's IP) is the real protocol.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from conftest import REPO, free_udp_port, stop_process

PY = sys.executable

CLIENT = textwrap.dedent(
    """
    import json, os, sys, threading, time
    import cv2
    from djitellopy import Tello

    sim_host, sim_port, client_port, state_port, video_port = sys.argv[1], *map(int, sys.argv[2:6])
    Tello.CONTROL_UDP_PORT = client_port  # where djitellopy binds ('', port) for replies
    Tello.STATE_UDP_PORT = state_port
    tello = Tello(host=sim_host, vs_udp=video_port)
    tello.address = (sim_host, sim_port)  # the drone's command port
    out = {"t": []}
    T0 = time.time()
    mark = lambda what: out["t"].append((what, round(time.time() - T0, 2)))
    tello.connect()
    out["battery_state"] = tello.get_battery()
    out["battery_query"] = tello.query_battery()
    out["height_before_cm"] = tello.get_height()
    tello.streamon()
    # get_frame_read() blocks while PyAV probes the stream (seconds): let it do so during the flight.
    opener = threading.Thread(target=tello.get_frame_read)
    opener.start()
    mark("streamon")
    tello.takeoff()
    mark("takeoff")
    out["height_hover_cm"] = tello.get_height()
    t0 = time.time()
    while time.time() - t0 < 2.0:  # two seconds of climbing
        tello.send_rc_control(0, 0, 60, 0)
        time.sleep(0.05)
    tello.send_rc_control(0, 0, 0, 0)
    time.sleep(1.0)
    out["height_after_rc_cm"] = tello.get_height()
    mark("rc")
    opener.join()
    reader = tello.get_frame_read()
    mark("reader")
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_7X7_100))
    ids, shape = [], None
    t0 = time.time()
    while time.time() - t0 < 15.0 and not ids:
        frame = reader.frame  # RGB from djitellopy's PyAV reader
        if frame is not None and frame.shape == (720, 960, 3):
            shape = list(frame.shape)
            found = det.detectMarkers(cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY))[1]
            ids = [] if found is None else sorted(int(i) for i in found.ravel())
        time.sleep(0.1)
    out["frame_shape"], out["marker_ids"] = shape, ids
    mark("frame")
    tello.land()
    mark("land")
    out["height_landed_cm"] = tello.get_height()
    tello.streamoff()
    reader.stop()
    print("RESULT " + json.dumps(out), flush=True)
    # djitellopy's __del__ would send streamoff again at interpreter exit, when its receiver thread
    # is gone, and wait 3 x 7 s for a reply: leave without it.
    os._exit(0)
    """
)


@pytest.mark.slow
def test_djitellopy_flies_the_simulator(tmp_path: Path) -> None:
    pytest.importorskip("djitellopy")
    # djitellopy binds its ports on every address: free there, not only on loopback
    client_port, state_port, video_port = (free_udp_port("0.0.0.0") for _ in range(3))
    truth_csv = tmp_path / "truth.csv"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sim = subprocess.Popen(
        [PY, "-m", "tellonav.cli", "sim", "--course", "config/courses/walls.yaml", "--address", "127.0.0.2",
         "--cmd-port", "0", "--state-port", str(state_port), "--video-port", str(video_port), "--seed", "3",
         "--truth-csv", str(truth_csv)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )
    client = None
    try:
        line = sim.stdout.readline() if sim.stdout else ""
        assert "serving" in line, (line, sim.stderr.read() if sim.poll() is not None and sim.stderr else "")
        sim_port = int(line.split("127.0.0.2:")[1].split()[0])
        script = tmp_path / "client.py"
        script.write_text(CLIENT)
        client = subprocess.run(
            [PY, str(script), "127.0.0.2", str(sim_port), str(client_port), str(state_port), str(video_port)],
            cwd=REPO, capture_output=True, text=True, timeout=90, env=env,
        )
        results = [ln for ln in client.stdout.splitlines() if ln.startswith("RESULT ")]
        assert client.returncode == 0 and results, client.stdout[-2000:] + client.stderr[-4000:]
        out = json.loads(results[0][len("RESULT "):])
    finally:
        stop_process(sim, timeout_s=5)
    assert sim.returncode == 0, sim.stderr.read() if sim.stderr else ""
    print(out["t"])

    assert out["battery_state"] == out["battery_query"] == 87
    assert out["height_before_cm"] == 0
    assert 70 <= out["height_hover_cm"] <= 90
    # rc ud 60 for 2 s: ~0.42 m/s after a 0.3 s lag -> about 0.7 m higher.
    assert out["height_after_rc_cm"] - out["height_hover_cm"] >= 50
    assert out["height_landed_cm"] <= 5
    assert out["frame_shape"] == [720, 960, 3]
    # From the take-off spot the camera faces the wall of markers 1..5 (walls.yaml).
    assert set(out["marker_ids"]) <= set(range(1, 12))
    assert len(set(out["marker_ids"]) & {1, 2, 3, 4, 5}) >= 3, out["marker_ids"]

    with truth_csv.open() as f:
        rows = list(csv.DictReader(f))
    z = [float(r["z_m"]) for r in rows]
    assert min(z) == pytest.approx(-1.0, abs=1e-6)  # walls.yaml: the floor is z = -1
    assert max(z) > -1.0 + 0.8 + 0.5  # the ground truth climbed with the rc as the state said
    assert z[-1] == pytest.approx(-1.0, abs=0.02)  # and came back down
