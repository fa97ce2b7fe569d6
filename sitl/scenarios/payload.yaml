# Calm air, but the vehicle carries 25 % more than its profile's mass: the true hover thrust is
# 25 % above the one the controller assumes, which its thrust integrator has to find.
scenario_version: 1
name: payload
seed: 3
payload_kg: 0.25
