"""``rpm_stage``: a simulated linear stage for the magnet, in its own process."""
