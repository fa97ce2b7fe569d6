"""The AscTec Pelican (AscTec AutoPilot) over its stock serial protocol (issue 16; docs/protocols.md part B).

So far the protocol layer only (``serial_protocol``: poll, response frames with the AscTec CRC, CTRL_INPUT);
the driver and the simulated AutoPilot on a pty are not written yet.
"""
