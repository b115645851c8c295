"""Fleets of UAVs (issue 25): association, separation and power over the single-UAV model."""
