"""`tellonav eval` as a process: the thesis's two real flights against OptiTrack (the figures of
../shared/data/thesis/README.md), files of every kind, the plot, and unusable inputs (one line, no traceback)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from tellonav.geometry import Transform
from tellonav.log import FlightLogWriter
from tellonav.messages import GroundTruth

TIMEOUT_S = 120

pytestmark = pytest.mark.process


def _eval(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tellonav.cli", "eval", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        cwd=REPO,
    )


def _many(argvs: list[list[str | Path]]) -> list[subprocess.CompletedProcess[str]]:
    with ThreadPoolExecutor(max_workers=2) as pool:  # a 2-core machine
        return list(pool.map(lambda a: _eval(*a), argvs))


# ----------------------------------------------------------------------------- the thesis's real flights

# flight: (matched samples, offset s, RMSE / median / max with no alignment, RMSE after SE(3)) from the README
THESIS = {
    "01": (1237, 30.61, (0.310, 0.115, 1.431), 0.251),
    "03": (1334, 24.38, (0.240, 0.134, 1.397), 0.191),
}


@pytest.mark.slow
@pytest.mark.parametrize("flight", list(THESIS))
def test_the_thesis_flights_against_motion_capture(testdata: Path, flight: str) -> None:
    """The offset within 1 s and the RMSE within 1 cm of the independent analysis, with no alignment and
    after SE(3), the MoCap body in the marker-1 rigid body's mean frame (``p' = Rmᵀ (p − o)``, not the
    thesis's ``+ o``)."""
    d = testdata / "thesis"
    argv: list[str | Path] = [d / f"flight_{flight}_estimate_tum.txt", d / f"flight_{flight}.csv", "--find-offset",
                              "--truth-body", "drone", "--truth-frame-body", "Drone_marker_cs", "--json"]  # fmt: skip
    runs = dict(zip(("none", "se3"), _many([[*argv, "--align", "none"], [*argv, "--align", "se3"]]), strict=True))
    samples, offset_s, (rmse, median, worst), rmse_se3 = THESIS[flight]
    for align, run in runs.items():
        assert run.returncode == 0, run.stderr
        out = json.loads(run.stdout)
        assert abs(out["offset_s"] - offset_s) < 1.0, align
        assert out["matched"] == samples and out["estimate"]["poses"] == samples
        assert out["align"] == align and out["frame"] == "Drone_marker_cs's mean frame"
        search = out["offset_search"]
        assert search["align"] == "none" and search["band_s"][0] <= out["offset_s"] <= search["band_s"][1]
        assert out["rpe"]["delta_m"] == 0.5 and out["rpe"]["pairs"] > 1000
        assert set(out["ate"]) >= {"rmse_m", "mean_m", "median_m", "max_m", "per_axis", "rotation"}
    none, se3 = (json.loads(runs[a].stdout) for a in ("none", "se3"))
    assert none["ate"]["rmse_m"] == pytest.approx(rmse, abs=0.01)
    assert none["ate"]["median_m"] == pytest.approx(median, abs=0.01)
    assert none["ate"]["max_m"] == pytest.approx(worst, abs=0.01)
    assert none["alignment"]["rotation_deg"] == 0.0
    assert se3["ate"]["rmse_m"] == pytest.approx(rmse_se3, abs=0.01)
    assert 0 < se3["alignment"]["rotation_deg"] < 15  # the marker body's axes were turned to the marker by hand


# ----------------------------------------------------------------------------- synthetic files

OFFSET_S = 4.321


def _motion(t_s: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(21)
    freq, amp, phase = rng.uniform(0.03, 0.3, (3, 4)), rng.uniform(0.2, 0.8, (3, 4)), rng.uniform(0, 6.3, (3, 4))
    return (amp[None] * np.sin(2 * math.pi * freq[None] * t_s[:, None, None] + phase[None])).sum(axis=2)


def _write_tum(path: Path, t_s: np.ndarray, p: np.ndarray) -> None:
    path.write_text("".join(f"{t:.6f} {x:.6f} {y:.6f} {z:.6f} 0 0 0 1\n" for t, (x, y, z) in zip(t_s, p, strict=True)))


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("eval")
    f = {name: d / name for name in ("est.tum", "truth.csv", "flight.mcap", "empty.tum", "bad.tum", "late.tum",
                                     "motive.csv", "binary.tum", "badtruth.csv", "notalog.mcap")}  # fmt: skip
    t_truth = np.arange(0.0, 60.0, 0.05)  # the simulator's 20 Hz truth, on the monotonic clock
    t_est = np.arange(0.0, 40.0, 1 / 15) + 0.01
    rng = np.random.default_rng(4)
    _write_tum(f["est.tum"], t_est, _motion(t_est + OFFSET_S) + rng.normal(0, 0.005, (len(t_est), 3)))
    f["truth.csv"].write_text(
        "stamp_ns,mono_ns,x_m,y_m,z_m,qx,qy,qz,qw\n"
        + "".join(f"{i * 50_000_000},{round(t * 1e9) + 10**12},{x:.5f},{y:.5f},{z:.5f},0,0,0,1\n"
                  for i, (t, (x, y, z)) in enumerate(zip(t_truth, _motion(t_truth), strict=True)))
    )  # fmt: skip
    with FlightLogWriter.open(f["flight.mcap"]) as w:
        for i, t in enumerate(np.arange(0.0, 20.0, 0.1)):
            stamp = round(t * 1e9) + 5_000_000_000
            p = _motion(np.array([t]))[0]
            w.on_ground_truth(GroundTruth(stamp - 1_000_000, Transform(np.eye(3), p)))
            w.write_pose("/slam/world_T_body", stamp, "world", Transform(np.eye(3), p + [0.03 * (i % 2), 0, 0]))
    f["empty.tum"].write_text("")
    f["bad.tum"].write_text("0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 1\n")
    _write_tum(f["late.tum"], t_est + 5000.0, _motion(t_est))  # the truth CSV's clock starts at 1000 s
    rows = [
        f"{i},{i / 100:.6f},-90,0,0,0.1,0,0.2,0.0004,-90,0,{i / 10:.3f},{i / 100:.3f},0.3,1,0.001" for i in range(300)
    ]
    f["motive.csv"].write_text(
        "Format Version,1.21,Take Name,t,Rotation Type,XYZ,Length Units,Meters,Coordinate Space,Global\n\n"
        ",," + ",".join(["Rigid Body"] * 14) + "\n"
        ",," + ",".join(["Drone_marker_cs"] * 7 + ["drone"] * 7) + "\n"
        ",," + ",".join(['"1"'] * 7 + ['"2"'] * 7) + "\n"
        ",," + ",".join((["Rotation"] * 3 + ["Position"] * 3 + ["Error Per Marker"]) * 2) + "\n"
        "Frame,Time,X,Y,Z,X,Y,Z,,X,Y,Z,X,Y,Z,\n" + "\n".join(rows) + "\n"
    )  # fmt: skip
    f["binary.tum"].write_bytes(bytes(range(256)))
    f["badtruth.csv"].write_text("stamp_ns,x,y,z\n1,2,3,4\n")
    f["notalog.mcap"].write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    (d / "folder").mkdir()
    f["folder"] = d / "folder"
    return f


def test_a_known_offset_is_found_between_a_tum_estimate_and_the_simulators_truth_csv(files) -> None:
    run = _eval(files["est.tum"], files["truth.csv"], "--find-offset", "--offset", "1000", "--offset-window", "10",
                "--json")  # fmt: skip
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    # the truth's mono_ns starts 1000 s later on the machine's clock: the offset is 1000 + 4.321 s
    assert out["offset_s"] == pytest.approx(1000 + OFFSET_S, abs=0.01)
    assert out["matched"] == out["estimate"]["poses"] == 600 and out["truth"]["kind"] == "truth-csv"
    assert out["ate"]["rmse_m"] == pytest.approx(0.005 * math.sqrt(3), rel=0.15)
    assert out["max_dt_s"] == 0.05 and out["offset_search"]["window_s"] == [990.0, 1010.0]


def test_a_flight_logs_slam_poses_against_its_own_ground_truth_with_a_plot(files, tmp_path: Path) -> None:
    from PIL import Image

    plot = tmp_path / "eval.png"
    run = _eval(files["flight.mcap"], files["flight.mcap"], "--offset", "-0.001", "--plot", plot)
    assert run.returncode == 0, run.stderr
    text = run.stdout
    assert "/slam/world_T_body: 200 poses" in text and "/sim/ground_truth: 200 poses" in text
    assert "matched:  200 of 200" in text
    assert "ATE:      position rmse 0.021" in text  # every other pose 3 cm off in x: sqrt(0.03² / 2)
    assert "per axis rmse x 0.021 (mean +0.015)  y 0.000 (mean +0.000)  z 0.000" in text
    with Image.open(plot) as im:
        assert im.size[0] > 1000 and im.size[1] > 500
        colours = im.convert("RGB").getcolors(maxcolors=1 << 20)
    assert colours is not None and len(colours) > 50  # drawn, not blank


def test_sim3_reports_a_known_scale(files, tmp_path: Path) -> None:
    t = np.arange(0.0, 30.0, 0.1)
    truth, est = tmp_path / "truth.tum", tmp_path / "est.tum"
    _write_tum(truth, t, _motion(t))
    _write_tum(est, t, _motion(t) * 0.4 + [1.0, 2.0, 0.0])
    run = _eval(est, truth, "--align", "sim3", "--json")
    out = json.loads(run.stdout)
    assert out["alignment"]["scale"] == pytest.approx(2.5, rel=1e-4) and out["ate"]["rmse_m"] < 1e-4


BAD = {
    "empty file": (["{empty.tum}", "{est.tum}"], "{empty.tum}: empty file: expected TUM lines"),
    "wrong columns": (["{bad.tum}", "{est.tum}"], "{bad.tum}:2: expected 8 numbers (stamp x y z qx qy qz qw), got 7"),
    "truth CSV header": (["{est.tum}", "{badtruth.csv}"], "{badtruth.csv}:1: not a truth CSV"),
    "missing rigid body": (["{est.tum}", "{motive.csv}", "--truth-body", "Drone"],
                           "{motive.csv}: --truth-body: no rigid body 'Drone' (the take has: Drone_marker_cs, drone)"),
    "missing frame body": (["{est.tum}", "{motive.csv}", "--truth-frame-body", "marker1"],
                           "--truth-frame-body: no rigid body 'marker1'"),
    "no overlap in time": (["{late.tum}", "{truth.csv}"],
                           "no estimate poses have a truth pose within 0.05 s at offset 0 s (estimate 5000.010"),
    "no overlap in the window": (["{late.tum}", "{truth.csv}", "--find-offset", "--offset-window", "5"],
                                 "no offset in [-5.00, 5.00] s matches 50% of the estimate's 600 poses with a truth "
                                 "pose within 0.05 s"),
    "motive as estimate": (["{motive.csv}", "{est.tum}"], "a Motive CSV export can only be the TRUTH"),
    "motive option, TUM truth": (["{est.tum}", "{est.tum}", "--truth-body", "drone"],
                                 "--truth-body: TRUTH {est.tum} is not a Motive CSV export"),
    "topic, TUM estimate": (["{est.tum}", "{est.tum}", "--estimate-topic", "/x"], "--estimate-topic: ESTIMATE"),
    "missing topic": (["{flight.mcap}", "{est.tum}", "--estimate-topic", "/slam/world_T_cam"],
                      "{flight.mcap}: no messages on /slam/world_T_cam (its pose topics: "),
    "not a log": (["{notalog.mcap}", "{est.tum}"], "{notalog.mcap}"),
    "binary": (["{binary.tum}", "{est.tum}"], "{binary.tum}:2: the estimate is not UTF-8 text"),
    "directory": (["{folder}", "{est.tum}"], "{folder}: cannot read the estimate: it is a directory"),
    "missing file": (["{est.tum}", "{folder}/nothing.csv"], "cannot read the truth: No such file or directory"),
    "max-dt zero": (["{est.tum}", "{est.tum}", "--max-dt", "0"], "--max-dt: must be a finite number in (0, 10] s"),
    "offset nan": (["{est.tum}", "{est.tum}", "--offset", "nan"], "--offset: must be a finite number"),
    "window alone": (["{est.tum}", "{est.tum}", "--offset-window", "3"], "--offset-window: only with --find-offset"),
    "plot folder": (["{est.tum}", "{est.tum}", "--plot", "{folder}/no/where.png"], "--plot: the folder"),
    "plot not png": (["{est.tum}", "{est.tum}", "--plot", "{folder}/x.pdf"], "--plot: {folder}/x.pdf must end in .png"),
}  # fmt: skip


def _fill(text: str, files: dict[str, Path]) -> str:
    for name, path in files.items():
        text = text.replace("{" + name + "}", str(path))
    return text


# the bad inputs the issue names run as processes; the rest through the same main() in this process (quicker)
AS_PROCESS = ("empty file", "wrong columns", "missing rigid body", "no overlap in time")


@pytest.fixture(scope="module")
def bad_runs(files) -> dict[str, subprocess.CompletedProcess[str]]:
    argvs: list[list[str | Path]] = [[_fill(a, files) for a in BAD[name][0]] for name in AS_PROCESS]
    return dict(zip(AS_PROCESS, _many(argvs), strict=True))


def _in_process(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    from tellonav import cli

    try:
        code = cli.main(["eval", *argv])
    except SystemExit as e:  # argparse's refusal of an option
        code = int(e.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("name", list(BAD))
def test_bad_input_is_one_line_and_a_failure(bad_runs, files, capsys, name: str) -> None:
    if name in bad_runs:
        run = bad_runs[name]
        code, out, err = run.returncode, run.stdout, run.stderr
    else:
        code, out, err = _in_process([_fill(a, files) for a in BAD[name][0]], capsys)
    expect = _fill(BAD[name][1], files)
    assert "Traceback" not in err + out, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert code != 0 and lines[0].startswith("tellonav"), lines[0]
    assert expect in lines[0], lines[0]
