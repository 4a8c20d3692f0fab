"""What crosses the bridge between companion and autopilot, and the bridge itself.

The vocabulary (`vocabulary`) and errors (`errors`) are shared by every layer; the
link, telemetry decoding, setpoint encoding and the Zenoh relay live beside them.
pymavlink types never leave this package.
"""
