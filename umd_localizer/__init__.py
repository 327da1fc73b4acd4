"""umd_localizer."""
