"""umd_controller."""
