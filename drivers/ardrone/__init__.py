"""The Parrot AR.Drone 2.0 (docs/protocols.md part A): AT commands (at.py), navdata (navdata.py); the video's
PaVE framing is companion/flow/pave.py."""
