"""rpm_observer."""
