"""Stage 3: stream compiled setpoints to motor drivers over CAN (python-can).

The submodules are imported on use, so that a driver simulator does not
pay for numpy (the streamer's statistics) on a small bench CPU.
"""

from hopper_fw._lazy import lazy_getattr

__all__ = [
    "AxisBus",
    "BusConfig",
    "StreamOptions",
    "HopperDriver",
    "OdriveDriver",
    "SimulatedDriver",
    "make_driver",
    "Streamer",
    "StreamStats",
    "preflight",
    "preflight_notes",
]

_WHERE = {
    "AxisBus": "config",
    "BusConfig": "config",
    "StreamOptions": "config",
    "HopperDriver": "simulator",
    "OdriveDriver": "simulator",
    "SimulatedDriver": "simulator",
    "make_driver": "simulator",
    "Streamer": "streamer",
    "StreamStats": "streamer",
    "preflight": "streamer",
    "preflight_notes": "streamer",
}

__getattr__ = lazy_getattr(__name__, _WHERE)
