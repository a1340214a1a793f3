"""The simulated hybrid rig: scenes with ground truth, an RS camera and an event camera behind a beam splitter."""

from drivers.sim.clock import ClockModel as ClockModel
from drivers.sim.clock import SyncConfig as SyncConfig
from drivers.sim.event_camera import EventCameraConfig as EventCameraConfig
from drivers.sim.rig import SceneConfig as SceneConfig
from drivers.sim.rig import SimConfig as SimConfig
from drivers.sim.rig import SimEventSource as SimEventSource
from drivers.sim.rig import SimFrameSource as SimFrameSource
from drivers.sim.rig import SimRig as SimRig
from drivers.sim.rs_camera import RSCameraConfig as RSCameraConfig
from drivers.sim.scenes import SCENES as SCENES

__all__ = ["SCENES", "ClockModel", "EventCameraConfig", "RSCameraConfig", "SceneConfig", "SimConfig",
           "SimEventSource", "SimFrameSource", "SimRig", "SyncConfig"]
