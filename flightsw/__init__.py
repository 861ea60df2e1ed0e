"""The flight software: a fixed-rate roll-rate loop written the way flight code is written."""
