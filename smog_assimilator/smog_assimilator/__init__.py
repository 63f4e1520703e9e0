"""smog_assimilator."""
