# The autopilot has no position source (no GPS, no flow sensor of its own): ArduCopter sends no
# LOCAL_POSITION_NED and refuses GUIDED ("requires position"); with ODOMETRY denied it gives no
# horizontal velocity at all. The companion must refuse to take off on vehicle odometry.
scenario_version: 1
name: no-position
seed: 7
autopilot:
  position: none
