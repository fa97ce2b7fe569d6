"""The built-in simulator: point-mass multirotor physics (Eqs. 1-2), sensors and protocol endpoints."""
