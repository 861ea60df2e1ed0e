"""The integration layer: wire contract, scenarios, MAVLink edge, MCAP recording, launcher."""
