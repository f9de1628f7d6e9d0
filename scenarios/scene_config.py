"""The nominal scenario: the ego inserted into flowing background traffic on a network."""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field

from networks.bounds import DURATION_S, SEED, Bound
from networks.presets import DEFAULT_NETWORK
from sumo_bridge.traffic_models import DEFAULT_TRAFFIC_MODEL


# What each numeric scene field may be, wherever it comes from (flags, grids, scene files): a run of
# 1e7 s allocates without bound, nan hangs SUMO; the highs are far beyond any sensible scene.
SCENE_BOUNDS: dict[str, Bound] = {
    "duration": DURATION_S,
    "seed": SEED,
    "density": Bound(0.0, 150.0),  # vehicles/km/lane: 150 is bumper to bumper
    "flow": Bound(0.0, 5000.0),  # vehicles/h/lane: more than twice a lane's capacity
    "ego_start": Bound(0.0, 1e6),  # m
    "ego_lane": Bound(0, 63, integer=True),
    "ego_speed": Bound(0.0, 100.0),  # m/s
    "warmup": Bound(0.0, 3600.0),  # s
    "side_traffic": Bound(0.0, 10.0),  # share of the main flow
    "ego_before_merge": Bound(0.0, 1e4),  # m
    "ego_green_after": Bound(0.0, 3600.0),  # s
    "begin": Bound(0.0, 1e7),  # s of SUMO's clock (a configuration's <time><begin>)
}


# fields added after scene keys were first stored: left out of a scene's identity while they are None
UNSET_OMITTED = ("routes", "route", "ego_before_merge", "ego_green_after", "begin", "additional", "ego", "ego_route")
AUTO_EGO = "auto"  # `ego`: the vehicle of the demand with a long and busy route (networks.user_demand.choose_ego)


@dataclass
class SceneConfig:
    network: str = DEFAULT_NETWORK  # preset name or .net.xml path
    traffic_model: str = DEFAULT_TRAFFIC_MODEL
    lane_change: str = "lc2013"
    duration: float = 20.0
    seed: int = 0
    density: float = 18.0  # background vehicles per km per lane
    flow: float | None = None  # vehicles per hour per lane; when set it defines the density (k = q / v)
    ego_start: float = 250.0  # m along the main route
    ego_lane: int = 1  # SUMO lane index (0 = the kerb lane: rightmost, leftmost on a lefthand net), clipped
    ego_speed: float | None = None  # m/s at insertion; None: 80 % of the lane speed limit
    model_overrides: dict[str, str] = field(default_factory=dict)
    # s of background traffic before the ego departs (lets side traffic arrive); None: until the number of the
    # demand's vehicles in the network settles (networks.user_demand.settle_time)
    warmup: float | None = 0.0
    side_traffic: float = 0.0  # flow from every other source (ramps, side streets), as a share of the main flow
    routes: str | None = None  # the user's SUMO route file(s), comma-separated: the background demand instead
    route: list[str] | None = None  # the ego's route edges (None, or not on the network: networks.routes.choose_route)
    ego_before_merge: float | None = None  # m: the ego starts this far before the first on-ramp merge of its route
    # s after the ego departs when the first traffic light on its route turns green for it (that light's program
    # is shifted at the start, sumo_bridge.signal_timing); None: the programs run as the network has them
    ego_green_after: float | None = None
    begin: float | None = None  # s: SUMO's clock at the start (a configuration's begin; None: 0)
    additional: str | None = None  # SUMO additional files, comma-separated (outputs and detectors left out)
    ego: str | None = None  # a vehicle of the demand taken over at its departure, or AUTO_EGO
    ego_route: list[str] | None = None  # [FROM, TO]: a new ego on the fastest path between these edges

    def to_dict(self) -> dict:
        """The fields; those added later are left out while unset, so earlier scene keys stay valid."""
        d = asdict(self)
        for key in UNSET_OMITTED:
            if d[key] is None:
                del d[key]
        return d

    def check(self, where: str = "scene") -> "SceneConfig":
        """Every numeric field within SCENE_BOUNDS (None allowed where the field is optional)."""
        for key, bound in SCENE_BOUNDS.items():
            value = getattr(self, key)
            if value is not None:
                bound.check(f"{where}: {key}", value)
        return self

    def key(self) -> str:
        """Identity of the scene (not of the planner): the expert rollout is cached under it."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]
