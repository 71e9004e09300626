"""Each car its own process over Eclipse Zenoh (``platoonmpc car``, ``run --net``).

:mod:`.world` (the clock, the plants, the true scene, the log), :mod:`.car_process` (one
:class:`~platoonmpc.platoon.car.Car` and the channel model of its incoming links),
:mod:`.wire` (the records they exchange, as versioned bytes), :mod:`.keys` (their key
expressions), :mod:`.session` (peer mode on loopback) and :mod:`.launch` (the world and
N car processes on one machine). docs/network.md describes the design.
"""
