"""The simulated Tello: physics and protocol (pure), faults, the UDP server and ``tellonav sim``.

``physics`` and ``drone`` are pure (time comes in as ``stamp_ns``); ``server`` owns sockets, threads
and the clock. ``render`` / ``encode`` (camera image and H.264) are used by the server for video.
"""
