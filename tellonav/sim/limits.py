"""The sane ranges of the simulator's settings, in one light module: the dataclasses that hold them
(:class:`~tellonav.sim.server.SimConfig`, :class:`~tellonav.sim.options.RenderOptions`,
:class:`~tellonav.sim.drone.DroneConfig`, :class:`~tellonav.sim.faults.FaultConfig`) check them, and
``tellonav sim`` / ``sim record`` check the same ones while parsing their options.
"""

from __future__ import annotations

from tellonav.config import Range

# Serving. Below 0.05x the simulated clock stands nearly still; above 20x the 4 ms control loop steps
# the physics too coarsely.
TIME_SCALE = Range(0.05, 20.0, "simulated s per wall s")
FPS = Range(1.0, 120.0, "frames/s")
KEYFRAME_INTERVAL = Range(1, 600, "frames", integer=True)
VIDEO_LATENCY = Range(0.0, 10.0, "s")
TRUTH_HZ = Range(1.0, 1000.0, "Hz")
NICE = Range(0, 19, "(niceness added)", integer=True)
DEFAULT_NICE = 10

# The drone.
BATTERY = Range(0.0, 100.0, "%")
FLIGHT_MINUTES = Range(0.5, 600.0, "min")  # how long a full battery hovers (a real Tello: about 13)

# The camera's degradations that still leave a picture (beyond them: a grey, white or black frame, or a
# blur kernel bigger than the image that takes seconds a frame).
NOISE = Range(0.0, 50.0, "grey levels")
BLUR = Range(0.0, 20.0, "px")
MOTION_BLUR = Range(0.0, 100.0, "px")
EXPOSURE = Range(0.1, 4.0, "(gain, 1 = as lit)")

# Link faults.
PROBABILITY = Range(0.0, 1.0, "(a probability)")
DELAY_MS = Range(0.0, 10_000.0, "ms")
