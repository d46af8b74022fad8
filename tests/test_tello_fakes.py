"""The loopback fakes of tests/fakes.py behave as the driver tests take them to."""

from __future__ import annotations

import socket

from fakes import FakeDrone


def test_fake_drone_answers_from_its_script() -> None:
    with FakeDrone() as drone, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
        client.bind(("127.0.0.1", 0))
        client.settimeout(2.0)
        client.sendto(b"battery?", (drone.ip, drone.port))
        assert client.recvfrom(64) == (b"87", (drone.ip, drone.port))
        client.sendto(b"rc 1 2 3 4", (drone.ip, drone.port))
        client.sendto(b"takeoff", (drone.ip, drone.port))
        assert client.recvfrom(64)[0] == b"ok"  # rc got no answer: the next datagram is takeoff's
        assert drone.commands() == ["battery?", "rc 1 2 3 4", "takeoff"]
