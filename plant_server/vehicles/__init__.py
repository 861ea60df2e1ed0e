"""The vehicles the stack flies, one module each (``plant = "<module>"`` in a scenario).

A vehicle module declares what the rest of the stack needs to know (``VEHICLE``, a
``bridge.wire.vehicle.VehicleSpec``: its scenario sections, sample and truth messages,
actuators, faults, end conditions) and builds its simulation (a ``plant_server.plant.Plant``)
when asked. Modules whose name starts with ``_`` are a vehicle's helpers, not vehicles.
"""
