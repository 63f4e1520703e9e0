"""smog_common."""
