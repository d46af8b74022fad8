"""Tello video (UDP port 11111): H.264 reassembly, decoding, and the receive/decode threads.

A Tello sends each encoded picture as UDP datagrams of one fixed size (1460 bytes on a real drone) with a
shorter last one; SPS (NAL type 7) and PPS (8) come as small datagrams before each keyframe. The byte
stream is Annex-B. ``H264Reassembler`` (pure) cuts it at start codes into access units; with
``tello_packets`` it also uses the datagram sizes: a datagram shorter than the full size ends a picture,
so a unit is emitted as soon as its last datagram arrives (no waiting for the next start code), and a
datagram that follows such an end but does not begin with a start code proves that data was lost. The
full size is the commonest size of the last ``FULL_SIZE_EVIDENCE`` datagrams that the next datagram
continued (did not begin with a start code): only a full datagram is continued, and one stray datagram
cannot change the commonest size. Before the first such evidence it is the largest size seen.

Loss the reassembler cannot see (no sequence numbers in the stream): a lost *full* datagram in the
middle of a picture. FFmpeg then either reports an error (the decoder drops until the next keyframe) or
conceals it silently.

Hostile input: anyone who can send with the drone's address reaches port 11111, so neither the
reassembler nor the decoder raises on any bytes. The reassembler's memory is bounded (a unit over
``MAX_UNIT_BYTES`` or ``MAX_UNIT_NALS`` is dropped, counted as ``oversized``, and it waits for the next
keyframe); the decoder refuses pictures over ``MAX_PICTURE_PIXELS`` before FFmpeg allocates them, and
after any error starts a fresh FFmpeg decoder at the next keyframe (an empty packet, for one, would
otherwise leave FFmpeg's decoder at end of stream for good). The receiving threads log and count
anything unexpected and go on; only a socket failure ends them.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import av

from tellonav.errors import WorkerFailed
from tellonav.h264 import nal_type
from tellonav.messages import AccessUnit, LinkObserver, VideoFrame
from tellonav.tello.udp import bind_udp, datagrams, wait_newer

log = logging.getLogger(__name__)

_SC3 = b"\x00\x00\x01"
_SC4 = b"\x00\x00\x00\x01"
NAL_SLICE, NAL_IDR, NAL_SEI, NAL_SPS, NAL_PPS, NAL_AUD = 1, 5, 6, 7, 8, 9
# NAL types that, after a picture's slices, open the next access unit (H.264 7.4.1.2.3).
_AU_OPENERS = frozenset({NAL_SEI, NAL_SPS, NAL_PPS, NAL_AUD, 14, 15, 16, 17, 18})
# Bounds on one access unit. The real Tello recordings' units are 8-14 kB of at most 3 NALs (SPS, PPS,
# IDR); 2 MiB and 1024 NALs leave room for any real encoder and keep a stream of garbage from filling
# memory.
MAX_UNIT_BYTES = 2 * 1024 * 1024
MAX_UNIT_NALS = 1024
# Full HD: a Tello streams 960x720 (1280x720 at most); FFmpeg refuses a larger picture an SPS declares
# before allocating it.
MAX_PICTURE_PIXELS = 1920 * 1088
# How many continued datagrams' sizes decide the full size. Not the largest size ever seen (as this
# once was): one oversized stray datagram then made every real full one look short, a picture's end, and
# every picture after it a gap, for the rest of the flight.
FULL_SIZE_EVIDENCE = 16


def _first_mb_is_zero(nal: bytes) -> bool:
    # first_mb_in_slice is ue(v): it is 0 exactly when the first bit after the NAL header is 1.
    sc = 4 if nal.startswith(_SC4) else 3
    return len(nal) > sc + 1 and bool(nal[sc + 1] & 0x80)


@dataclass(frozen=True)
class ReassemblerStats:
    payloads: int
    bytes_in: int
    units: int  # access units emitted for decoding
    keyframes: int  # of which keyframes
    skipped_before_sync: int  # complete units dropped before the first SPS+PPS+IDR
    junk_bytes: int  # bytes outside any NAL (before the first start code, or after a gap)
    gaps: int  # detected losses
    dropped_after_gap: int  # units dropped because of a gap, until the next keyframe
    oversized: int  # units dropped for outgrowing MAX_UNIT_BYTES or MAX_UNIT_NALS (then: the next keyframe)
    synced: bool  # an SPS, a PPS and an IDR have been seen: pictures can be decoded


class H264Reassembler:
    """Annex-B byte stream -> AccessUnits (pure; ``stamp_ns`` is the receive time of each payload).

    SPS + PPS + IDR form one keyframe unit; an IDR that arrives without them gets the last SPS/PPS
    prepended, so every keyframe unit decodes on its own. Nothing is emitted before the first keyframe
    with known SPS/PPS (counted in ``skipped_before_sync``); after a detected gap, nothing until the next
    keyframe. A unit's stamp is that of the payload holding its last byte. Raises nothing on any bytes;
    a unit over MAX_UNIT_BYTES or MAX_UNIT_NALS is dropped (``oversized``) and treated like a gap.
    """

    def __init__(self, tello_packets: bool = True) -> None:
        self._tello = tello_packets
        self._buf = bytearray()  # the NAL being received, starting with its start code
        self._in_nal = False  # False: bytes before the next start code are junk
        self._au: list[bytes] = []
        self._au_bytes = 0
        self._au_vcl = False
        self._au_idr = False
        self._au_stamp = 0
        self._sps: bytes | None = None
        self._pps: bytes | None = None
        self._synced = False
        self._need_keyframe = False
        self._largest = 0  # the full size until a continued datagram shows it
        self._continued_sizes: collections.deque[int] = collections.deque(maxlen=FULL_SIZE_EVIDENCE)
        self._prev_size = -1
        self._prev_short = False
        self._prev_stamp = 0
        self._payloads = self._bytes = self._units = self._keyframes = 0
        self._skipped = self._junk = self._gaps = self._dropped_gap = self._oversized = 0

    def stats(self) -> ReassemblerStats:
        return ReassemblerStats(
            self._payloads, self._bytes, self._units, self._keyframes, self._skipped, self._junk,
            self._gaps, self._dropped_gap, self._oversized, self._synced,
        )  # fmt: skip

    def mark_gap(self) -> None:
        """Data was lost (known to the caller): drop the unit in progress and wait for a keyframe."""
        self._gaps += 1
        self._dropped_gap += 1  # the unit the lost bytes belonged to (it may be the one in progress)
        self._drop_unit()
        self._buf.clear()
        self._in_nal = False
        self._need_keyframe = True

    def feed(self, payload: bytes, stamp_ns: int) -> list[AccessUnit]:
        """Add one datagram's payload; returns the access units it completed (often none or one)."""
        out: list[AccessUnit] = []
        self._payloads += 1
        self._bytes += len(payload)
        continued = not self._in_nal_start(payload)
        if self._tello and continued and self._prev_size >= 0:
            self._continued_sizes.append(self._prev_size)
        if self._tello and self._prev_short and continued:
            # The previous datagram ended a picture, so this one must begin a NAL: something was lost.
            self.mark_gap()
        old_len = len(self._buf)
        self._buf += payload
        new_start = old_len  # index in _buf where this payload's bytes begin
        pos = max(3, old_len - 2) if self._in_nal else 0
        while True:
            i = self._buf.find(_SC3, pos)
            if i < 0:
                break
            start = i - 1 if i > 0 and self._buf[i - 1] == 0 else i
            if self._in_nal and start >= 3:
                nal = bytes(self._buf[:start])
                self._on_nal(nal, stamp_ns if start > new_start else self._prev_stamp, out)
            elif not self._in_nal:
                self._junk += start
            del self._buf[:start]
            new_start -= start
            self._in_nal = True
            pos = 3
        if not self._in_nal and len(self._buf) > 3:
            # Junk: keep 3 bytes, which may be the beginning of a start code split across payloads.
            self._junk += len(self._buf) - 3
            del self._buf[:-3]
        elif self._in_nal and len(self._buf) + self._au_bytes > MAX_UNIT_BYTES:
            # A NAL that never ends: drop it and its unit; its remaining bytes are junk until a start code.
            self._oversized += 1
            self._drop_unit()
            self._buf.clear()
            self._in_nal = False
            self._need_keyframe = True
        short = len(payload) < self._full_size()
        self._largest = max(self._largest, len(payload))
        self._prev_size = len(payload)
        if self._tello and short and self._in_nal:
            # A short datagram ends the picture: its last NAL is complete now.
            self._on_nal(bytes(self._buf), stamp_ns, out)
            self._buf.clear()
            self._in_nal = False
            if self._au_vcl:
                self._finish_au(out)
        self._prev_short = short
        self._prev_stamp = stamp_ns
        return out

    def flush(self) -> list[AccessUnit]:
        """End of stream: complete the NAL and unit in progress."""
        out: list[AccessUnit] = []
        if self._in_nal:
            self._on_nal(bytes(self._buf), self._prev_stamp, out)
        else:
            self._junk += len(self._buf)
        self._buf.clear()
        self._in_nal = False
        if self._au_vcl:
            self._finish_au(out)
        return out

    def _full_size(self) -> int:
        if not self._continued_sizes:
            return self._largest
        counts = collections.Counter(self._continued_sizes)
        return max(counts, key=lambda size: (counts[size], size))  # the commonest; a tie: the larger

    @staticmethod
    def _in_nal_start(payload: bytes) -> bool:
        return payload.startswith(_SC3) or payload.startswith(_SC4)

    def _on_nal(self, nal: bytes, stamp_ns: int, out: list[AccessUnit]) -> None:
        t = nal_type(nal)
        if t < 0:
            return  # two start codes in a row
        vcl = t in (NAL_SLICE, NAL_IDR)
        if self._au_vcl and (t in _AU_OPENERS or (vcl and _first_mb_is_zero(nal))):
            self._finish_au(out)
        self._au.append(nal)
        self._au_bytes += len(nal)
        self._au_vcl |= vcl
        self._au_idr |= t == NAL_IDR
        self._au_stamp = stamp_ns
        if t == NAL_SPS:
            self._sps = nal
        elif t == NAL_PPS:
            self._pps = nal
        if self._au_bytes > MAX_UNIT_BYTES or len(self._au) > MAX_UNIT_NALS:
            # e.g. endless parameter sets or slices that never open a new unit; _buf is the caller's
            self._oversized += 1
            self._drop_unit()
            self._need_keyframe = True

    def _drop_unit(self) -> None:
        self._au, self._au_bytes, self._au_vcl, self._au_idr = [], 0, False, False

    def _finish_au(self, out: list[AccessUnit]) -> None:
        nals, keyframe, stamp = self._au, self._au_idr, self._au_stamp
        self._drop_unit()
        if not self._synced:
            if not (keyframe and self._sps is not None and self._pps is not None):
                self._skipped += 1
                return
            self._synced = True
        if self._need_keyframe:
            if not keyframe:
                self._dropped_gap += 1
                return
            self._need_keyframe = False
        if keyframe:
            types = {nal_type(n) for n in nals}
            head = [p for p, k in ((self._sps, NAL_SPS), (self._pps, NAL_PPS)) if k not in types and p is not None]
            nals = head + nals
            self._keyframes += 1
        self._units += 1
        out.append(AccessUnit(stamp, b"".join(nals), keyframe))


@dataclass(frozen=True)
class DecoderStats:
    units: int  # access units given to decode()
    pictures: int  # pictures decoded
    errors: int  # units FFmpeg refused
    dropped_until_keyframe: int  # units not decoded because a keyframe was awaited

    @property
    def saw_picture(self) -> bool:
        return self.pictures > 0


class H264Decoder:
    """Decodes AccessUnits with PyAV, one unit per ``av.Packet`` (no parser latency), BGR output.

    Starts at a keyframe; after a decode error or ``mark_gap()`` it drops units until the next keyframe.
    Raises nothing on any bytes: a unit FFmpeg refuses (or an empty one, or a picture over
    MAX_PICTURE_PIXELS) is counted in ``errors``, and the next keyframe is decoded by a fresh FFmpeg
    decoder, so no garbage can leave it stuck. Not thread-safe: one decoding thread owns it.
    """

    def __init__(self) -> None:
        self._ctx = self._new_context()
        self._need_keyframe = True
        self._units = self._pictures = self._errors = self._dropped = 0

    @staticmethod
    def _new_context() -> av.CodecContext:
        ctx = av.CodecContext.create("h264", "r")
        ctx.options = {"max_pixels": str(MAX_PICTURE_PIXELS)}
        return ctx

    def stats(self) -> DecoderStats:
        return DecoderStats(self._units, self._pictures, self._errors, self._dropped)

    def mark_gap(self) -> None:
        """Units were lost before the next one: resume at the next keyframe."""
        self._need_keyframe = True

    def decode(self, unit: AccessUnit) -> list[VideoFrame]:
        """Decode one unit; the frames carry the unit's stamp and a running picture index."""
        self._units += 1
        if self._need_keyframe and not unit.keyframe:
            self._dropped += 1
            return []
        if not unit.data:  # an empty av.Packet is FFmpeg's end-of-stream: it would decode nothing after it
            self._failed("empty access unit")
            return []
        try:
            frames = self._convert(self._ctx.decode(av.Packet(unit.data)), unit.stamp_ns)
        except av.FFmpegError as e:
            self._failed(e)
            return []
        self._need_keyframe = False
        return frames

    def _failed(self, why: object) -> None:
        self._errors += 1
        self._need_keyframe = True
        # The next unit decoded is a keyframe with its SPS and PPS: a fresh decoder needs nothing else,
        # and whatever state the bad unit left in this one (end of stream, a garbage SPS) is gone.
        self._ctx = self._new_context()
        log.debug("h264 decode error (waiting for a keyframe): %s", why)

    def flush(self, stamp_ns: int) -> list[VideoFrame]:
        """End of stream: pictures the codec still holds (none for the Tello's B-frame-less stream)."""
        try:
            frames = self._ctx.decode(None)
        except av.FFmpegError:
            return []
        return self._convert(frames, stamp_ns)

    def _convert(self, frames: Iterable[av.VideoFrame], stamp_ns: int) -> list[VideoFrame]:
        out = []
        for f in frames:
            out.append(VideoFrame(stamp_ns, self._pictures, f.to_ndarray(format="bgr24")))
            self._pictures += 1
        return out


@dataclass(frozen=True)
class VideoStats:
    packets: int  # datagrams from the drone
    foreign: int  # datagrams from other addresses, ignored
    queue_dropped: int  # units dropped because the decoder fell behind (oldest first)
    errors: int  # unexpected exceptions in the receive or decode thread (logged, the datagram or unit skipped)
    reassembler: ReassemblerStats
    decoder: DecoderStats


class VideoReceiver:
    """Receives video on ``local_addr``: a receive thread reassembles, a decode thread decodes.

    Units pass through a queue of ``queue_size``; when it is full the oldest is dropped (counted) and the
    decoder resumes at the next keyframe. Only the newest VideoFrame is kept (``latest()``,
    ``wait_frame()``); its stamp is the receive time of its unit's last datagram (``clock``, monotonic
    ns). Every unit also goes to ``observer.on_access_unit``; an observer's exception is kept and
    re-raised by ``check()`` while reception goes on. Any other unexpected exception in either thread is
    logged and counted (``errors``), and the thread goes on after a gap (the decoder resumes at the next
    keyframe). Only a socket failure ends the threads; ``check()`` re-raises it as WorkerFailed.
    """

    def __init__(
        self,
        drone_ip: str | None,
        local_addr: tuple[str, int] = ("0.0.0.0", 11111),
        observer: LinkObserver | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        queue_size: int = 8,
        tello_packets: bool = True,
    ) -> None:
        if queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        self._drone_ip = drone_ip
        self._observer = observer
        self._clock = clock
        self._queue_size = queue_size
        self._reassembler = H264Reassembler(tello_packets=tello_packets)
        self._decoder = H264Decoder()
        self._sock = bind_udp(local_addr, "video")
        self._sock.settimeout(0.1)
        self._lock = threading.Lock()
        self._units_cv = threading.Condition(self._lock)  # queue not empty / stop
        self._frame_cv = threading.Condition(self._lock)  # new frame / failure
        self._queue: collections.deque[AccessUnit] = collections.deque()
        self._gap_pending = False
        self._latest: VideoFrame | None = None
        self._packets = self._foreign = self._queue_dropped = self._errors = 0
        self._error: BaseException | None = None
        self._observer_error: BaseException | None = None
        self._stop = threading.Event()
        self._rx = threading.Thread(target=self._guard, args=(self._receive_loop,), name="tello-video-rx", daemon=True)
        self._dec = threading.Thread(target=self._guard, args=(self._decode_loop,), name="tello-video-dec", daemon=True)
        self._rx.start()
        self._dec.start()

    @property
    def local_addr(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def latest(self) -> VideoFrame | None:
        with self._lock:
            return self._latest

    def wait_frame(self, after_index: int = -1, timeout_s: float = 1.0) -> VideoFrame | None:
        """The newest frame whose index is > ``after_index``, waiting up to ``timeout_s``; None on timeout."""
        with self._lock:
            return wait_newer(
                self._frame_cv, lambda: self._latest, lambda f: f.index > after_index, timeout_s, self._raise_if_failed
            )

    def stats(self) -> VideoStats:
        with self._lock:
            return VideoStats(
                self._packets, self._foreign, self._queue_dropped, self._errors, self._reassembler.stats(),
                self._decoder.stats(),
            )  # fmt: skip

    def check(self) -> None:
        with self._lock:
            self._raise_if_failed()

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            self._units_cv.notify_all()
        self._rx.join(timeout=2.0)
        self._dec.join(timeout=2.0)
        self._sock.close()

    # ------------------------------------------------------------------ threads

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise WorkerFailed(f"video receiver failed: {self._error!r}") from self._error
        if self._observer_error is not None:
            raise WorkerFailed(f"video observer failed: {self._observer_error!r}") from self._observer_error

    def _guard(self, loop: Callable[[], None]) -> None:
        try:
            loop()
        except Exception as e:
            if isinstance(e, OSError) and self._stop.is_set():
                return  # the socket closed on purpose
            log.exception("video thread failed")
            with self._lock:
                if self._error is None:
                    self._error = e
                self._frame_cv.notify_all()
            self._stop.set()

    def _count_error(self, what: str, e: Exception) -> None:
        with self._lock:
            self._errors += 1
            n = self._errors
        if n <= 3 or n % 1000 == 0:  # a bug: say so, but a sender repeating the datagram must not flood the log
            log.error("video %s raised %r (%d such so far); skipped", what, e, n, exc_info=n == 1)

    def _receive_loop(self) -> None:
        # recvfrom's OSError (a socket failure or close) leaves through _guard; nothing else ends the loop.
        for payload, addr in datagrams(self._sock, self._stop, 65536):
            try:
                self._receive(payload, addr[0], self._clock())
            except Exception as e:
                self._count_error("datagram", e)
                with self._lock:
                    self._reassembler.mark_gap()  # whatever it held may be inconsistent now: resync
                    self._gap_pending = True

    def _receive(self, payload: bytes, sender_ip: str, stamp_ns: int) -> None:
        if self._drone_ip is not None and sender_ip != self._drone_ip:
            with self._lock:
                self._foreign += 1
            return
        with self._lock:
            self._packets += 1
            units = self._reassembler.feed(payload, stamp_ns)
        for unit in units:
            # the decoder first: the picture's latency must not include the flight log's write (which
            # closes and compresses a chunk about once a second)
            with self._lock:
                if len(self._queue) >= self._queue_size:
                    self._queue.popleft()
                    self._queue_dropped += 1
                    self._gap_pending = True  # the decoder must not decode past a missing unit
                self._queue.append(unit)
                self._units_cv.notify()
            if self._observer is not None:
                try:
                    self._observer.on_access_unit(unit)
                except Exception as e:  # an observer bug must not stop reception; check() reports it
                    with self._lock:
                        first, self._observer_error = self._observer_error is None, self._observer_error or e
                        self._frame_cv.notify_all()
                    if first:  # once: a broken observer fails on every unit
                        log.exception("video observer failed")

    def _decode_loop(self) -> None:
        while True:
            with self._lock:
                while not self._queue and not self._stop.is_set():
                    self._units_cv.wait(0.2)
                if self._stop.is_set():
                    return
                unit = self._queue.popleft()
                gap, self._gap_pending = self._gap_pending, False
            try:
                if gap:
                    self._decoder.mark_gap()
                frames = self._decoder.decode(unit)  # outside the lock: the receiver must never wait on FFmpeg
            except Exception as e:  # the decoder raises nothing by contract; a bug skips one unit, not the stream
                self._count_error("access unit", e)
                self._decoder.mark_gap()
                continue
            if frames:
                with self._lock:
                    self._latest = frames[-1]
                    self._frame_cv.notify_all()
