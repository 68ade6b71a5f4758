"""The wire to a real vehicle.

:mod:`.link` is the UDP protocol of ``docs/protocol.md`` and :class:`.link.UdpVehicle`, the
vehicle at the other end of it. The simulated plants belong to their vehicles
(:mod:`lmpc_cli.vehicles`: :func:`lmpc_cli.vehicles.make_plant`).
"""
