"""One module per energy family; all work in metres in the ego frame (see base.Scene)."""
from .base import GuidanceScene
from .braking import Braking
from .collision import CollisionAvoidance
from .combined import combined
from .crossing import CrossingTime, OwnLane
from .drivable import DrivableArea
from .headway import HeadwayGuard
from .lane_change import LaneChange
from .speed import SpeedBand, TargetSpeed
from .ttc import TTC, TTCGuard

__all__ = ["GuidanceScene", "Braking", "CollisionAvoidance", "combined", "CrossingTime", "OwnLane", "DrivableArea", "HeadwayGuard", "LaneChange", "SpeedBand", "TargetSpeed", "TTC", "TTCGuard"]
