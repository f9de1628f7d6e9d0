"""Road geometry: network generators, the network cache and LaneMap.

The lowest layer of the project: it imports nothing from sumo_bridge, planners or scenarios.
"""

import importlib

# the package's names, imported on first use: `import networks.errors` (every layer's errors) must not pull in
# shapely, scipy and the generators (the training code runs where only torch and numpy are)
_EXPORTS = {
    "UserError": "networks.errors",
    "HighwayParams": "networks.highway", "build_highway": "networks.highway", "main_edge_ids": "networks.highway",
    "LaneMap": "networks.lanemap",
    "DEFAULT_NETWORK": "networks.presets", "PRESETS": "networks.presets", "resolve_network": "networks.presets",
    "main_route": "networks.routes", "route_lanes": "networks.routes",
    "UrbanGridParams": "networks.urban", "build_urban_grid": "networks.urban",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'networks' has no attribute {name!r}")
