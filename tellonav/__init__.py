"""tellonav: the drone's world — the Tello link, a simulated Tello, the flight log and the command line.

Frames (see README): ``world`` (origin marker's frame, z up), ``body`` (x forward, y left, z up),
``cam`` (optical: x right, y down, z forward), ``marker<id>`` (x right and y up along the printed
image, z out of its face). ``a_T_b`` maps points from frame b into frame a.
"""

__version__ = "0.1.0"
