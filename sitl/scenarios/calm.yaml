# No wind; sensors with small noise and no bias. The default scenario.
scenario_version: 1
name: calm
seed: 1
