"""rpm_sim."""
