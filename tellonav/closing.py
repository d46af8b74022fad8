"""A base for what holds sockets, threads or files until ``close()``: it is its own context manager."""

from __future__ import annotations

from typing import Self


class Closing:
    """``with X(...) as x:`` gives ``x`` itself and calls ``x.close()`` on the way out, raised or not."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
