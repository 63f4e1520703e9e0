"""smog_planner."""
