"""Skills: parameter vectors Θ → tool waypoints → per-step 6D tool displacements."""

from celebi.skills.waypoints import ToolPose, Waypoint, WaypointPath

__all__ = ["ToolPose", "Waypoint", "WaypointPath"]
