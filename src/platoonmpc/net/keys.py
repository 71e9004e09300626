"""Zenoh key expressions of one networked run (``platoonmpc/<run>/...``).

============================  ==========  ===============================================
key                           publisher   what (:mod:`.wire`)
============================  ==========  ===============================================
``<root>/tick/<car>``         world       the car's tick: START, STEP, END or ABORT
``<root>/report/<car>``       car         HELLO, READY, STEP (its step record), FINAL
``<root>/v2v/<car>``          car         its V2V broadcast (the in-process bytes, wrapped)
``<root>/alive/world``        world       liveliness token: the world is up
``<root>/alive/car/<car>``    car         liveliness token: the car process is up
============================  ==========  ===============================================

``<root>`` is ``platoonmpc/<run>``; the run id keeps two runs on one Zenoh network apart.
"""

from __future__ import annotations

import hashlib
import json
import re

from ..errors import ConfigError

__all__ = ["Keys", "check_run_id", "config_digest"]

_RUN_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")


def check_run_id(run_id: str) -> str:
    """A run id usable as one key chunk (letters, digits, ``_ . -``; 1–64 characters).

    Raises
    ------
    ConfigError
        Naming ``--run-id``.
    """
    if not isinstance(run_id, str) or not _RUN_ID.fullmatch(run_id):
        raise ConfigError(f"--run-id: {run_id!r} is not a key chunk (1-64 characters of "
                          "letters, digits, '_', '.', '-')")
    return run_id


class Keys:
    """The key expressions of run ``run_id``."""

    def __init__(self, run_id: str):
        self.root = f"platoonmpc/{check_run_id(run_id)}"

    def tick(self, car: int) -> str:
        return f"{self.root}/tick/{int(car)}"

    def report(self, car: int | str) -> str:
        return f"{self.root}/report/{car}"

    def v2v(self, car: int) -> str:
        return f"{self.root}/v2v/{int(car)}"

    @property
    def world_alive(self) -> str:
        return f"{self.root}/alive/world"

    def car_alive(self, car: int | str) -> str:
        return f"{self.root}/alive/car/{car}"

    def car_of(self, key: str) -> int | None:
        """The car id a ``.../<car>`` key ends in (None if it does not)."""
        tail = str(key).rsplit("/", 1)[-1]
        return int(tail) if tail.isdigit() else None


def config_digest(run) -> int:
    """A 64-bit digest of a resolved RunConfig: a car must run the world's configuration
    (its HELLO carries it)."""
    text = json.dumps(run.model_dump(mode="json"), sort_keys=True)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little")
