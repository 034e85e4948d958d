"""The motion-capture bridge: rigid-body poses in, the simulator's sensing keys out.

`formation mocap` reads poses (a mocap system through the `motioncapture` package, a replayed
recording, or PX4 telemetry over MAVSDK) and publishes sim/<id>/bearings (7) and sim/mocap
exactly as `formation sim` does, so agents and the ground station cannot tell the difference.
Imports formation, protocol and transport only.
"""
