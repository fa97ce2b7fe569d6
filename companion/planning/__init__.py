"""High-level controller: trajectory planning, the speed planner and the state machine (pure)."""
