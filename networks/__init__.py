"""Road geometry: network generators, the network cache and LaneMap.

The lowest layer of the project: it imports nothing from sumo_bridge, planners or scenarios.
"""

from networks.errors import UserError
from networks.highway import HighwayParams, build_highway, main_edge_ids
from networks.lanemap import LaneMap
from networks.presets import DEFAULT_NETWORK, PRESETS, resolve_network
from networks.routes import main_route, route_lanes
from networks.urban import UrbanGridParams, build_urban_grid

__all__ = [
    "DEFAULT_NETWORK",
    "PRESETS",
    "HighwayParams",
    "LaneMap",
    "UrbanGridParams",
    "UserError",
    "build_highway",
    "build_urban_grid",
    "main_edge_ids",
    "main_route",
    "route_lanes",
    "resolve_network",
]
