"""The odometry envelope (the paper's premise): fly only as fast as the camera's flow can measure.

The fastest speed the flow can measure at this height and frame rate (``flow.max_flow_px`` of image
motion per frame, companion.flow.geometry), times ``flow.envelope_margin_norm``, scaled by the flow's
smoothed quality; ``flow.low_quality_speed_m_s`` while the flow is poor; 0 (hold) with no flow at all
for ``flow.lost_timeout_s``. The control loop caps the planner's speed with it.
"""

from __future__ import annotations

from companion.flow.geometry import pixel_speed_limit_m_s


def envelope_limit_m_s(profile, flow_node, height_m: float | None, now_s: float) -> float | None:
    """The speed limit the flow allows now; None when not flying on the camera (``flow_node`` None)."""
    if flow_node is None:
        return None
    last = flow_node.last_sample
    flow = profile.flow
    if height_m is None or last is None or now_s - last.stamp_s > flow.lost_timeout_s:
        return 0.0  # no measurable flow: hold (the estimate is dead reckoning)
    cam = profile.camera
    limit = flow.envelope_margin_norm * pixel_speed_limit_m_s(flow.max_flow_px, min(cam.fx_px, cam.fy_px), height_m,
                                                              cam.rate_hz)
    quality = flow_node.quality_norm  # smoothed over ~0.2 s: one poor frame does not brake the vehicle
    if quality < flow.low_quality_norm:
        return min(limit, flow.low_quality_speed_m_s)
    return max(limit * quality, min(limit, flow.low_quality_speed_m_s))
