"""Import the real packages before collection: pytest's importlib mode would otherwise make
stand-in namespace packages of the folders of the same name (smog_drone_sim/ ...)."""
import smog_assimilator  # noqa: F401
import smog_bringup  # noqa: F401
import smog_common  # noqa: F401
import smog_drone_sim  # noqa: F401
import smog_planner  # noqa: F401
