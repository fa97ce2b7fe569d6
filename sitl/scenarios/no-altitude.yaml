# Nothing measures the height: no rangefinder, no barometer altitude in HIGHRES_IMU, and no position
# estimate of the autopilot (so no local z either). The companion must refuse to take off.
scenario_version: 1
name: no-altitude
seed: 8
rangefinder:
  enabled: false
autopilot:
  position: none
  barometer: false
