"""smog_bringup."""
