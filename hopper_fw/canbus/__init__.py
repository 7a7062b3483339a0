"""Stage 3: stream compiled setpoints to motor drivers over CAN (python-can)."""

from hopper_fw.canbus.config import AxisBus, BusConfig, StreamOptions
from hopper_fw.canbus.simulator import HopperDriver, OdriveDriver, SimulatedDriver, make_driver
from hopper_fw.canbus.streamer import Streamer, StreamStats, preflight

__all__ = ["AxisBus", "BusConfig", "StreamOptions", "HopperDriver", "OdriveDriver",
           "SimulatedDriver", "make_driver", "Streamer", "StreamStats", "preflight"]
