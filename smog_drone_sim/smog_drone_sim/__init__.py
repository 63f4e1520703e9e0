"""smog_drone_sim."""
