"""Where the live service's frames come from: a connected Tello (the newest picture and each new state)
or a flight log replayed, paced by its stamps or as fast as it goes. An edge: threads, clocks, files."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from slam.inputs import InputFrame, open_input


def live_source(
    tello: Any, stop: threading.Event, idle_s: float = 1.0, on_skipped: Callable[[int], None] | None = None
) -> Iterator[InputFrame]:
    """The newest frame and each new state of a connected Tello. The driver decodes every picture (the
    H.264 references need them) but keeps only the newest, so pictures decoded while the service was busy
    are never estimated, and no backlog builds: ``on_skipped(n)`` hears how many each time."""
    last_index = -1
    last_state_ns = -1
    while not stop.is_set():
        frame = tello.frames.wait_frame(last_index, idle_s)
        tello.check()  # a dead receiver thread surfaces here, not as silence
        state = tello.state
        if state is not None and state.stamp_ns != last_state_ns:
            last_state_ns = state.stamp_ns
            yield InputFrame(state.stamp_ns, state=state)
        if frame is not None:
            if on_skipped is not None and last_index >= 0 and frame.index > last_index + 1:
                on_skipped(frame.index - last_index - 1)
            last_index = frame.index
            yield InputFrame(frame.stamp_ns, image=frame.image)


def newer_frame(tello: Any) -> Callable[[int], bool]:
    """``SlamService.newer_frame_waiting`` for a connected Tello: its driver holds a decoded picture
    newer than the frame of that stamp."""

    def waiting(stamp_ns: int) -> bool:
        latest = tello.frames.latest()
        return latest is not None and latest.stamp_ns > stamp_ns

    return waiting


def replay_source(
    path: Path, realtime: bool, stop: threading.Event, on_skipped: Callable[[int], None] | None = None
) -> Iterator[InputFrame]:
    """Frames and states of a flight log in log order (every picture decoded). ``realtime`` paces them
    by their stamps and, as live, passes over a picture already later than one frame interval (the next
    is due): a slow step leaves no backlog. ``on_skipped(1)`` hears each."""
    t_first: int | None = None
    wall0 = time.monotonic_ns()
    last_image_ns: int | None = None
    for item in open_input(path):
        if stop.is_set():
            return
        if realtime:
            t_first = item.stamp_ns if t_first is None else t_first
            delay = (item.stamp_ns - t_first) - (time.monotonic_ns() - wall0)
            if delay > 0:
                time.sleep(delay / 1e9)
            if item.image is not None:
                late = last_image_ns is not None and -delay > item.stamp_ns - last_image_ns
                last_image_ns = item.stamp_ns
                if late and item.state is None:
                    if on_skipped is not None:
                        on_skipped(1)
                    continue
        yield item
