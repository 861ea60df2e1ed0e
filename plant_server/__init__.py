"""The plant: the simulated vehicle (flight and roll dynamics, sensors, fins) and its process."""
