"""State estimation: an EKF over world position, velocity and attitude (pure core + measurement models)."""
