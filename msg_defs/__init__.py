"""msg_defs."""
