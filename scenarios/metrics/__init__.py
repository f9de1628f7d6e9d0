"""nuPlan-style closed-loop metrics: pure functions of a RunLog and a LaneMap (as nuplan-devkit's
nuplan/planning/metrics/ defines them)."""
# Bump when a metric's definition changes: every stored result and batch row records it, so numbers
# computed by different metric code are never compared unknowingly.
METRICS_VERSION = 2

from ._common import overlaps
from .adversary import AdversaryCollisionResult, adversary_collisions, adversary_index
from .collisions import Collision, CollisionResult, classify_collision, is_at_fault, no_at_fault_collisions
from .comfort import BOUNDS as COMFORT_BOUNDS
from .comfort import ComfortResult, comfort, comfort_signals
from .drivable_area import DrivableAreaResult, drivable_area_compliance
from .driving_direction import DrivingDirectionResult, direction_score, driving_direction_compliance, progress_along_lanes
from .occupancy import EgoOccupancy, ego_occupancy
from .progress import ProgressResult, arc_length_along, ego_progress_along_expert, progress_ratio
from .realism import (adversary_histograms, adversary_realism, controlled_window, pooled_deviation, realism_deviation,
                      realism_floor, reference_histograms)
from .realism import histograms as realism_histograms
from .realism import signals as realism_signals
from .red_light import RedLightResult, red_light_crossings
from .score import MULTIPLIERS, WEIGHTS, combine, score_run
from .speed_limit import SpeedLimitResult, lane_speed_limits, speed_limit_compliance
from .ttc import TTCResult, time_to_collision, ttc_within_bound

__all__ = [
    "METRICS_VERSION", "score_run", "combine", "MULTIPLIERS", "WEIGHTS",
    "no_at_fault_collisions", "classify_collision", "is_at_fault", "Collision", "CollisionResult",
    "drivable_area_compliance", "DrivableAreaResult",
    "driving_direction_compliance", "direction_score", "progress_along_lanes", "DrivingDirectionResult",
    "ego_progress_along_expert", "arc_length_along", "progress_ratio", "ProgressResult",
    "ttc_within_bound", "time_to_collision", "TTCResult",
    "speed_limit_compliance", "lane_speed_limits", "SpeedLimitResult",
    "comfort", "comfort_signals", "ComfortResult", "COMFORT_BOUNDS",
    "ego_occupancy", "EgoOccupancy", "red_light_crossings", "RedLightResult",
    "adversary_collisions", "adversary_index", "overlaps", "AdversaryCollisionResult",
    "realism_signals", "realism_histograms", "realism_deviation", "reference_histograms", "adversary_realism",
    "adversary_histograms", "pooled_deviation", "controlled_window", "realism_floor",
]
