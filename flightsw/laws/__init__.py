"""The control laws, one module each (``[controller] law = "<module>"`` in a scenario).

Each law is C-style: its configuration and its state are records of numbers, and its step is a
pure function of them, the sample and ``dt``; no clock, no I/O, no globals. Gains are computed
when the flight software is configured (python-control and scipy do the design) and fly as
numbers. A law module declares itself as ``LAW`` (``flightsw.core.Law``); modules whose name
starts with ``_`` are helpers.
"""
