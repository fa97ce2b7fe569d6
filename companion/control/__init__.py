"""Mid-level controller: PID, filters and the position/speed/yaw/altitude cascade (pure)."""
