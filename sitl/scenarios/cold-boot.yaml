# The autopilot is powered on as the SITL starts: everything of its boot is simulated as recorded
# (tests/data/*/README.md). ArduCopter refuses arming for ~23 s ("Accels inconsistent", "Gyros
# inconsistent") and, with GPS, GUIDED for ~42 s; PX4 refuses arming until its local position is valid.
scenario_version: 1
name: cold-boot
seed: 5
autopilot:
  boot: cold
