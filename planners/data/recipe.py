"""The data recipe: which simulations to record and how to slice them. Stored in every manifest."""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field

import numpy as np

from networks.highway import HighwayParams
from networks.urban import UrbanGridParams
from sumo_bridge.observation import ObservationConfig

# a compact observation for highways on a CPU budget; the bridge's defaults are larger
COMPACT_OBSERVATION = ObservationConfig(num_neighbors=16, past_frames=21, num_lanes=24, lane_points=20,
                                        num_route_lanes=6, num_static=5, radius=80.0, segment_length=20.0,
                                        route_mode="lane")


URBAN_KINDS = ("grid", "mixed")


def _urban_network(rng: np.random.Generator, nuplan_share: float) -> dict:
    """One urban network of the mixed recipe: the converted nuPlan intersection (a share), else a grid."""
    if rng.random() < nuplan_share:
        return {"preset": "nuplan-intersection"}
    return {"urban": asdict(UrbanGridParams(columns=int(rng.integers(3, 6)), rows=int(rng.integers(3, 6)),
                                             block=float(rng.choice([120.0, 150.0, 180.0, 220.0])),
                                             lanes=int(rng.integers(1, 4))))}


@dataclass(frozen=True)
class SimSpec:
    """One recorded simulation."""

    network: dict  # HighwayParams fields, {"preset": name} or {"urban": UrbanGridParams fields}
    traffic_model: str
    lane_change: str
    density: float
    seed: int
    overrides: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Recipe:
    sims: int = 32
    seed: int = 0
    warmup_s: float = 20.0
    record_s: float = 60.0
    past_frames: int = 21
    future_frames: int = 80
    predicted_neighbors: int = 10
    stride_frames: int = 10  # one sample time every second
    egos_per_time: int = 6
    urban_share: float = 0.15
    observation: ObservationConfig = COMPACT_OBSERVATION
    # "grid": every urban simulation on the urban-grid preset; "mixed": grids of random size, block and lane
    # count (signalised and priority junctions), and the converted nuPlan intersection (its own lights)
    urban: str = "grid"
    nuplan_share: float = 0.25  # of the mixed recipe's urban simulations: the converted nuPlan intersection

    def __post_init__(self) -> None:
        if self.urban not in URBAN_KINDS:
            raise ValueError(f"urban must be one of {', '.join(URBAN_KINDS)}, not {self.urban!r}")
        if not 0.0 <= self.nuplan_share <= 1.0:
            raise ValueError(f"nuplan_share must lie in [0, 1], not {self.nuplan_share}")

    def to_dict(self) -> dict:
        d = asdict(self)
        if d["urban"] == "grid":
            del d["urban"]  # added later: the recipes before it keep their keys
        if self.urban == "grid" or self.nuplan_share == 0.25:
            del d["nuplan_share"]  # likewise; a grid recipe draws no nuPlan network
        return d

    def key(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:12]

    def sim_specs(self) -> list[SimSpec]:
        """Deterministic per seed: networks, models, densities and lane-change models drawn at random."""
        rng = np.random.default_rng(self.seed)
        models = ["idm", "eidm", "krauss", "acc", "w99"]
        specs = []
        for k in range(self.sims):
            if rng.random() < self.urban_share:
                net = {"preset": "urban-grid"} if self.urban == "grid" else _urban_network(rng, self.nuplan_share)
                density = float(rng.uniform(8, 25))
            else:
                curvature = str(rng.choice(["straight", "constant", "s-curve"], p=[0.4, 0.3, 0.3]))
                events = rng.random(3) < [0.35, 0.25, 0.25]
                net = asdict(HighwayParams(
                    lanes=int(rng.integers(2, 6)), length=2000.0, curvature=curvature,
                    radius=float(rng.choice([500.0, 800.0, 1200.0])), on_ramp=bool(events[0]),
                    off_ramp=bool(events[1]), lane_drop=bool(events[2])))
                density = float(rng.uniform(8, 35))
            overrides = {}
            model = str(rng.choice(models))
            if model in ("idm", "eidm"):
                overrides = {"tau": f"{rng.uniform(1.0, 1.8):.2f}", "accel": f"{rng.uniform(0.8, 2.0):.2f}"}
            overrides["lcAssertive"] = f"{rng.uniform(1.0, 3.0):.2f}"
            overrides["lcSpeedGain"] = f"{rng.uniform(0.5, 3.0):.2f}"
            lane_change = "sl2015" if rng.random() < 0.25 else "lc2013"
            specs.append(SimSpec(net, model, lane_change, density, int(self.seed * 100_000 + k), overrides))
        return specs
