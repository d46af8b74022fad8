"""H.264 reassembly and decoding: the real Tello recordings (TELLONAV_TESTDATA), loss and corruption
recovery on a synthetic keyframe-every-10 stream, and the VideoReceiver over loopback UDP."""

from __future__ import annotations

import itertools
import random
import socket
import threading
import time
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest
from conftest import free_udp_port
from fakes import Recorder

from tellonav.errors import WorkerFailed
from tellonav.messages import AccessUnit, LinkObserver, VideoFrame
from tellonav.tello.video import H264Decoder, H264Reassembler, VideoReceiver, nal_type
from tellonav.testdata import split_lp32

MAX_PAYLOAD = 1460


def read_lp32(path: Path) -> list[bytes]:
    return split_lp32(path.read_bytes())


def reference_frames(path: Path) -> list[np.ndarray]:
    with av.open(str(path)) as container:
        return [f.to_ndarray(format="bgr24") for f in container.decode(video=0)]


Run = tuple[list[AccessUnit], list[VideoFrame], H264Reassembler, H264Decoder]


def run(payloads: list[bytes], tello_packets: bool = True) -> Run:
    """Feed payloads (stamp = datagram index) through reassembler and decoder, flushing at the end."""
    r, d = H264Reassembler(tello_packets=tello_packets), H264Decoder()
    units: list[AccessUnit] = []
    frames: list[VideoFrame] = []
    for i, p in enumerate(payloads):
        for u in r.feed(p, i):
            units.append(u)
            frames += d.decode(u)
    for u in r.flush():
        units.append(u)
        frames += d.decode(u)
    frames += d.flush(len(payloads))
    return units, frames, r, d


# ---------------------------------------------------------------- real Tello data


@pytest.fixture
def tello_video(testdata: Path) -> Path:
    d = testdata / "tello_video"
    if not (d / "test_packets.lp32").is_file():
        pytest.skip(f"Tello recordings not found in {d}")
    return d


def test_real_packets_give_the_same_68_frames_as_decoding_the_whole_file(tello_video: Path) -> None:
    packets = read_lp32(tello_video / "test_packets.lp32")
    assert len(packets) == 1082
    units, frames, r, d = run(packets)
    ref = reference_frames(tello_video / "test.h264")
    assert len(ref) == 68 and len(frames) == 68
    for got, want in zip(frames, ref, strict=True):
        assert np.array_equal(got.image, want)
    assert [f.index for f in frames] == list(range(68))
    # SPS + PPS + IDR form the one keyframe unit; nothing was lost or skipped; the units are the stream.
    assert units[0].keyframe and units[0].data.startswith(packets[0] + packets[1])  # SPS, PPS, then the IDR
    assert nal_type(packets[0]) == 7 and nal_type(packets[1]) == 8 and nal_type(packets[2]) == 5
    assert sum(u.keyframe for u in units) == 1
    assert b"".join(u.data for u in units) == (tello_video / "test.h264").read_bytes()
    st = r.stats()
    assert st.synced and st.gaps == 0 and st.skipped_before_sync == 0 and st.junk_bytes == 0
    assert d.stats().errors == 0 and d.stats().saw_picture


def test_units_are_emitted_at_their_last_datagram_without_parse_latency(tello_video: Path) -> None:
    packets = read_lp32(tello_video / "test_packets.lp32")
    r, d = H264Reassembler(), H264Decoder()
    ends = np.cumsum([len(p) for p in packets])  # stream offset just past each datagram
    offset = 0
    for i, p in enumerate(packets):
        for u in r.feed(p, i):
            offset += len(u.data)
            # the unit's last byte is in datagram i: it came out the moment that datagram arrived
            assert int(np.searchsorted(ends, offset)) == i == u.stamp_ns
            frames = d.decode(u)
            if d.stats().units <= 60:  # FFmpeg shows 60 pictures immediately, then skips a damaged run
                assert len(frames) == 1 and frames[0].stamp_ns == i
    assert offset == ends[-1]


def test_midstream_capture_gives_no_picture_and_says_so(tello_video: Path) -> None:
    data = (tello_video / "file.h264").read_bytes()
    t0 = time.monotonic()
    units, frames, r, d = run([data[i : i + MAX_PAYLOAD] for i in range(0, len(data), MAX_PAYLOAD)])
    assert time.monotonic() - t0 < 10.0
    assert units == [] and frames == []
    st = r.stats()
    assert not st.synced and st.skipped_before_sync == 60  # its 60 P slices, none decodable
    assert not d.stats().saw_picture


def test_short_capture_gives_4_frames(tello_video: Path) -> None:
    data = (tello_video / "temp.h264").read_bytes()
    units, frames, _, _ = run([data[i : i + MAX_PAYLOAD] for i in range(0, len(data), MAX_PAYLOAD)])
    assert len(frames) == 4
    ref = reference_frames(tello_video / "temp.h264")
    assert all(np.array_equal(a.image, b) for a, b in zip(frames, ref, strict=True))
    # the second IDR arrived without SPS/PPS: they were prepended, so every keyframe unit stands alone
    key = [u for u in units if u.keyframe]
    assert len(key) == 2 and all(nal_type(u.data) == 7 for u in key)


def test_arbitrary_chunking_without_tello_packet_rules(tello_video: Path) -> None:
    data = (tello_video / "test.h264").read_bytes()
    rng = random.Random(11)
    chunks, i = [], 0
    while i < len(data):
        n = rng.randint(1, 4000)
        chunks.append(data[i : i + n])
        i += n
    _, frames, _, _ = run(chunks, tello_packets=False)
    ref = reference_frames(tello_video / "test.h264")
    assert len(frames) == 68 and all(np.array_equal(a.image, b) for a, b in zip(frames, ref, strict=True))


def test_decode_error_drops_until_the_next_keyframe(tello_video: Path) -> None:
    packets = read_lp32(tello_video / "test_packets.lp32")
    units, _, _, _ = run(packets)
    rng = random.Random(5)
    garbage = AccessUnit(0, b"\x00\x00\x00\x01\x41" + bytes(rng.randrange(256) for _ in range(3000)), False)
    d = H264Decoder()
    assert len(d.decode(units[0])) == 1
    assert d.decode(garbage) == []
    assert all(d.decode(u) == [] for u in units[1:6])  # P frames after the error: not decoded
    assert len(d.decode(units[0])) == 1  # resumes at a keyframe
    assert len(d.decode(units[1])) == 1
    st = d.stats()
    assert (st.errors, st.dropped_until_keyframe, st.pictures) == (1, 5, 3)


# ---------------------------------------------------------------- synthetic stream, a keyframe every 10


def encode_stream(n_frames: int = 40, gop: int = 10) -> list[bytes]:
    """Encoded access units of a moving noise picture (libx264, SPS/PPS repeated before each IDR)."""
    ctx = av.CodecContext.create("libx264", "w")
    ctx.width, ctx.height, ctx.pix_fmt = 320, 240, "yuv420p"
    ctx.time_base = Fraction(1, 30)
    ctx.options = {
        "preset": "ultrafast",
        "tune": "zerolatency",
        "x264-params": f"keyint={gop}:min-keyint={gop}:scenecut=0:repeat-headers=1:bframes=0",
    }
    base = np.random.default_rng(3).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    out = []
    for i in range(n_frames):
        f = av.VideoFrame.from_ndarray(np.roll(base, 4 * i, axis=1), format="bgr24")
        f.pts = i
        out += [bytes(p) for p in ctx.encode(f)]
    out += [bytes(p) for p in ctx.encode(None)]
    return out


def tello_datagrams(units: list[bytes]) -> list[tuple[int, bytes]]:
    """Split like a Tello: parameter sets as small datagrams, slices in 1460-byte datagrams. (unit, data)"""
    out = []
    for k, au in enumerate(units):
        starts, i = [], au.find(b"\x00\x00\x01")
        while i >= 0:
            starts.append(i - 1 if i > 0 and au[i - 1] == 0 else i)
            i = au.find(b"\x00\x00\x01", i + 3)
        starts.append(len(au))
        picture = b""
        for a, b in itertools.pairwise(starts):
            nal = au[a:b]
            if nal_type(nal) in (6, 7, 8):
                out.append((k, nal))
            else:
                picture += nal
        out += [(k, picture[i : i + MAX_PAYLOAD]) for i in range(0, len(picture), MAX_PAYLOAD)]
    return out


@pytest.fixture(scope="module")
def synthetic() -> tuple[list[bytes], list[np.ndarray]]:
    units = encode_stream()
    d = av.CodecContext.create("h264", "r")
    ref = [f.to_ndarray(format="bgr24") for u in units for f in d.decode(av.Packet(u))]
    assert len(ref) == 40
    return units, ref


def test_synthetic_stream_decodes_whole(synthetic) -> None:
    units, ref = synthetic
    _, frames, r, _ = run([p for _, p in tello_datagrams(units)])
    assert len(frames) == 40 and all(np.array_equal(a.image, b) for a, b in zip(frames, ref, strict=True))
    assert r.stats().keyframes == 4


def test_lost_first_datagram_is_detected_and_decoding_resumes_at_next_keyframe(synthetic) -> None:
    units, ref = synthetic
    grams = tello_datagrams(units)
    lost = next(i for i, (k, _) in enumerate(grams) if k == 13)  # the first datagram of picture 13
    _, frames, r, d = run([p for i, (_, p) in enumerate(grams) if i != lost])
    st = r.stats()
    assert st.gaps == 1 and st.dropped_after_gap == 7  # pictures 13..19
    assert len(frames) == 33
    for got, want in zip(frames, ref[:13] + ref[20:], strict=True):
        assert np.array_equal(got.image, want)
    assert d.stats().errors == 0


def test_any_single_lost_datagram_never_breaks_the_stream(synthetic) -> None:
    units, ref = synthetic
    grams = tello_datagrams(units)
    rng = random.Random(2024)
    candidates = [i for i, (k, _) in enumerate(grams) if 1 <= k < 30]
    for lost in rng.sample(candidates, 12):
        _, frames, _, _ = run([p for i, (_, p) in enumerate(grams) if i != lost])
        # whatever was lost (detected, refused by FFmpeg or concealed), the last group is intact
        assert len(frames) >= 10
        for got, want in zip(frames[-10:], ref[30:], strict=True):
            assert np.array_equal(got.image, want)


# ---------------------------------------------------------------- VideoReceiver over loopback UDP


def send_paced(packets: list[bytes], to: tuple[str, int], src_ip: str = "127.0.0.1") -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((src_ip, 0))
        for p in packets:
            s.sendto(p, to)
            if len(p) < 1458:  # after each picture's last datagram, give the receiver a moment
                time.sleep(0.003)


def test_video_receiver_over_udp_with_real_packets(tello_video: Path) -> None:
    packets = read_lp32(tello_video / "test_packets.lp32")
    port = free_udp_port()
    log = Recorder()
    rx = VideoReceiver("127.0.0.1", ("127.0.0.1", port), observer=log, queue_size=256)
    try:
        assert rx.latest() is None and rx.wait_frame(timeout_s=0.05) is None
        first_wait: list[VideoFrame | None] = []
        waiter = threading.Thread(target=lambda: first_wait.append(rx.wait_frame(-1, timeout_s=5.0)))
        waiter.start()
        send_paced(packets, ("127.0.0.1", port))
        waiter.join()
        deadline = time.monotonic() + 10.0
        while rx.stats().decoder.units < 120 and time.monotonic() < deadline:
            time.sleep(0.01)
        last = rx.wait_frame(66, timeout_s=5.0)
        st = rx.stats()
        rx.check()
    finally:
        rx.close()
    assert first_wait and first_wait[0] is not None
    assert st.packets == 1082 and st.foreign == 0
    assert st.reassembler.units == 120 and st.queue_dropped == 0
    assert st.decoder.pictures == 68
    assert len(log.units) == 120 and log.units[0].keyframe
    ref = reference_frames(tello_video / "test.h264")
    assert last is not None and last.index == 67 and np.array_equal(last.image, ref[-1])


def test_video_receiver_ignores_other_senders_and_reports_an_observer_failure_while_going_on() -> None:
    class Broken(LinkObserver):
        def on_access_unit(self, unit: AccessUnit) -> None:
            raise RuntimeError("observer bug")

    port = free_udp_port()
    rx = VideoReceiver("127.0.0.2", ("127.0.0.1", port), observer=Broken())
    try:
        units = encode_stream(n_frames=2)
        grams = [p for _, p in tello_datagrams(units)]
        send_paced(grams, ("127.0.0.1", port), src_ip="127.0.0.9")  # a stranger: ignored
        deadline = time.monotonic() + 3.0
        while rx.stats().foreign < len(grams) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert rx.stats().packets == 0
        rx.check()
        send_paced(grams, ("127.0.0.1", port), src_ip="127.0.0.2")  # the drone: reaches the observer
        deadline = time.monotonic() + 5.0
        while rx.stats().decoder.pictures < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert rx.stats().decoder.pictures == 2  # the observer's bug did not stop reception or decoding
        assert rx._rx.is_alive() and rx._dec.is_alive()
        with pytest.raises(WorkerFailed, match=r"video observer failed: RuntimeError\('observer bug'\)"):
            rx.check()
    finally:
        rx.close()


def test_full_queue_drops_oldest_and_the_decoder_resumes_only_at_a_keyframe(tello_video: Path) -> None:
    packets = read_lp32(tello_video / "test_packets.lp32")
    completes: list[int] = []  # index of the datagram that completes each unit
    r = H264Reassembler()
    for i, p in enumerate(packets):
        completes += [i] * len(r.feed(p, i))
    port = free_udp_port()
    rx = VideoReceiver("127.0.0.1", ("127.0.0.1", port), queue_size=2)
    entered, gate = threading.Event(), threading.Event()
    real_decode = rx._decoder.decode

    def held_decode(unit: AccessUnit) -> list[VideoFrame]:
        entered.set()
        gate.wait(10.0)  # hold the decode thread: the receiver must keep going on its own
        return real_decode(unit)

    rx._decoder.decode = held_decode  # type: ignore[method-assign]
    try:
        send_paced(packets[: completes[0] + 1], ("127.0.0.1", port))
        assert entered.wait(5.0)  # unit 0 (the keyframe) is being decoded
        send_paced(packets[completes[0] + 1 : completes[9] + 1], ("127.0.0.1", port))
        deadline = time.monotonic() + 5.0
        while rx.stats().reassembler.units < 10 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert rx.stats().queue_dropped == 7  # units 1..7 pushed out by 8 and 9 (queue of 2)
        gate.set()
        while rx.stats().decoder.units < 3 and time.monotonic() < deadline + 5.0:
            time.sleep(0.01)
        st = rx.stats()
        rx.check()
    finally:
        gate.set()
        rx.close()
    assert st.decoder.pictures == 1  # the keyframe
    assert st.decoder.dropped_until_keyframe == 2  # 8 and 9 follow a hole: not decoded
