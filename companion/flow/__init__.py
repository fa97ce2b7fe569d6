"""Down-facing camera optical flow: features, tracking, derotation and metric velocity (issue 4)."""
