"""The nuPlan GeoPackage schema as far as the converter relies on it (as nuplan-devkit reads it:
nuplan/common/maps/nuplan_map/).

Kept as data so the reader, the validator and the test-map writer agree on one list.
"""

from __future__ import annotations

# layer -> (geometry type, columns the converter reads besides fid). Every layer must be present.
LAYERS: dict[str, tuple[str | None, tuple[str, ...]]] = {
    "lanes_polygons": (
        "Polygon",
        ("lane_fid", "lane_group_fid", "lane_index", "speed_limit_mps", "left_boundary_fid", "right_boundary_fid"),
    ),
    "baseline_paths": ("LineString", ("lane_fid", "lane_connector_fid")),
    "lane_connectors": (
        "LineString",
        (
            "exit_lane_fid",
            "entry_lane_fid",
            "lane_group_connector_fid",
            "speed_limit_mps",
            "traffic_light_stop_line_fids",
            "intersection_fid",
        ),
    ),
    "lane_groups_polygons": ("Polygon", ()),
    "lane_group_connectors": ("Polygon", ("from_lane_group_fid", "to_lane_group_fid", "intersection_fid")),
    "intersections": ("Polygon", ()),
    "boundaries": ("LineString", ("boundary_type_fid",)),
    "gen_lane_connectors_scaled_width_polygons": ("Polygon", ("lane_connector_fid",)),
    "road_segments": ("Polygon", ()),
    "generic_drivable_areas": ("Polygon", ()),
    "carpark_areas": ("Polygon", ()),
    "stop_polygons": ("Polygon", ()),
    "crosswalks": ("Polygon", ()),
    "meta": (None, ("key", "value")),
}

# Also in every nuPlan map, written by the test-map writer, not needed by the converter.
OTHER_LAYERS: dict[str, str] = {"walkways": "Polygon", "traffic_lights": "Point", "dubins_nodes": "Point"}

DRIVABLE_LAYERS = ("road_segments", "intersections", "generic_drivable_areas", "carpark_areas")
CRS_KEY = "projectedCoordSystem"
STORAGE_CRS = "EPSG:4326"
