"""nuPlan GeoPackage maps -> SUMO networks (the layers nuplan-devkit's map API reads: nuplan/common/maps/nuplan_map/).

``convert`` does the whole job; the modules are its stages: ``reader`` (pyogrio + pyproj),
``model`` (validation), ``crop``, ``plainxml`` (the mapping), ``idmap``, ``drivable``, ``fidelity``.
``testmaps`` writes small maps in the exact schema for tests and benchmarks.
"""

from networks.nuplan.convert import Conversion, convert

__all__ = ["Conversion", "convert"]
