"""Analysis of fitted flights: segments, velocities, phases, sample tables and validation."""
