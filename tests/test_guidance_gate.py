"""Ego defence, the threat gate: a guided ego guides a plan only when its unguided sample is threatened, and
without a threat drives exactly the unguided plan."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from networks.errors import UserError
from networks.presets import resolve_network
from planners.diffusion.planner import DiffusionPlanner, shipped_weights
from planners.guidance.config import load_guidance, parse_guidance
from planners.guidance.planner import GuidedDiffusionPlanner
from sumo_bridge.observation import ObservationBuilder
from sumo_bridge.planner import PlannerContext
from sumo_bridge.vehicle import VehicleParams

from .guidance_helpers import constant_velocity, highway_history, highway_road, scene

torch.set_num_threads(1)

ENERGIES = [{"type": "collision", "agent": 0, "lateral": False}, {"type": "ttc_guard", "lead": 5},
            {"type": "lane_change", "agent": 0, "always": True, "weight": 0.2}]
THREAT = [{"type": "collision", "agent": 0, "lateral": False}, {"type": "ttc_guard", "lead": 5},
          {"type": "headway", "time_gap": 0.5, "weight": 0.05}]


def _spec(gate: dict):
    gate = {"energy": THREAT, **gate}
    return parse_guidance({"guidance": {"sampler": "dps", "energy": ENERGIES, "gate": gate}}, "t.toml")


@pytest.mark.parametrize("gate, says", [
    ({"hold_s": 1.0}, "needs threshold"),
    ({"threshold": -1.0}, "must be >= 0"),
    ({"threshold": "high"}, "must be a finite number"),
    ({"threshold": 0.5, "energy": []}, "needs at least one [[guidance.gate.energy]]"),
    ({"threshold": 0.5, "energy": [{"type": "nearness"}]}, "unknown energy type 'nearness'"),
    ({"threshold": 0.5, "after": 1}, "unknown key(s) after"),
])
def test_bad_gate_tables_are_one_line_errors(gate, says):
    with pytest.raises(UserError, match=None) as err:
        _spec(gate)
    assert says in str(err.value) and "\n" not in str(err.value)


def test_the_gate_measures_its_own_energies_and_holds():
    gate = _spec({"threshold": 0.5, "hold_s": 1.0}).gate
    assert [(w, type(e).__name__) for w, e in gate.energy.terms] == \
        [(1.0, "CollisionAvoidance"), (1.0, "TTCGuard"), (0.05, "HeadwayGuard")]
    calm = scene([(0, 0), (40, 0), (0, 3.5)], [25.0, 25.0, 25.0])  # a lead at the same speed, a car beside
    closing = scene([(0, 0), (25, 0)], [25.0, 10.0])  # a car 25 m ahead at 10 m/s: contact in ~2 s
    assert not gate.guide(constant_velocity(calm).float(), calm.to(torch.float32), 0.0)
    assert gate.threat < 0.05
    assert gate.guide(constant_velocity(closing).float(), closing.to(torch.float32), 1.0)
    assert gate.threat > 0.5
    assert gate.guide(constant_velocity(calm).float(), calm.to(torch.float32), 1.9)  # held for 1 s ...
    assert not gate.guide(constant_velocity(calm).float(), calm.to(torch.float32), 2.1)  # ... then released
    gate.guide(constant_velocity(closing).float(), closing.to(torch.float32), 3.0)
    gate.reset()
    assert not gate.guide(constant_velocity(calm).float(), calm.to(torch.float32), 3.1)


def test_the_shipped_defend_preset_is_gated():
    spec = load_guidance("defend")
    assert spec.gate is not None and spec.gate.threshold > 0
    assert {type(e).__name__ for _, e in spec.gate.energy.terms} == {"CollisionAvoidance", "TTCGuard"}
    assert all(e is not g for _, e in spec.energy.terms for _, g in spec.gate.energy.terms)  # its own objects


def test_an_untriggered_gate_drives_the_unguided_plan_and_a_triggered_one_guides():
    lm, edges, route, lane1 = highway_road()
    context = PlannerContext(resolve_network("highway-3lane"), lm, edges, route, 0.1, VehicleParams(), 3)
    free = DiffusionPlanner(shipped_weights("dit"), "dit")
    never = GuidedDiffusionPlanner(shipped_weights("dit"), "dit", guidance=_spec({"threshold": 1e9}))
    always = GuidedDiffusionPlanner(shipped_weights("dit"), "dit", guidance=_spec({"threshold": 0.0}))
    obs = ObservationBuilder(lm).build(highway_history(lm, lane1, lm.left[lane1], 10.0), "ego", route,
                                       config=free.observation_config)
    plans = []
    for p in (free, never, always):
        p.reset(context)
        plans.append(p.plan(obs))
    assert np.array_equal(plans[0].x, plans[1].x) and np.array_equal(plans[0].y, plans[1].y)
    assert np.array_equal(free.neighbor_predictions, never.neighbor_predictions, equal_nan=True)
    assert never.guidance.gate.threat <= 1e9 and always.guidance.gate.threat > 0.0
    assert not np.allclose(plans[0].x, plans[2].x)  # guided: another sampler and the energies' steps
