"""Synthetic scenes for the guidance tests: a straight three-lane road along x, agents at constant speed."""
from __future__ import annotations

import numpy as np
import torch

from planners.guidance.energies.base import GuidanceScene
from planners.guidance.geometry import LineTensors, SceneMap

DT = 0.1


def straight_map(dtype=torch.float64) -> SceneMap:
    xs = np.linspace(-100.0, 200.0, 61)
    lines = [np.stack([xs, np.full_like(xs, y)], -1) for y in (-3.5, 0.0, 3.5)]
    lanes = LineTensors.from_list(lines, [1.75] * 3, dtype)
    edges = LineTensors.from_list([np.stack([xs, np.full_like(xs, y)], -1) for y in (-5.25, 5.25)], [0.0, 0.0], dtype)
    return SceneMap(lanes, LineTensors.from_list([lines[1]], [1.75], dtype), edges)


def scene(starts, speeds, dtype=torch.float64, smap: SceneMap | None = None) -> GuidanceScene:
    """Agents at starts [(x, y)] heading along +x with speeds; row 0 is the ego."""
    A = len(starts)
    cur = torch.zeros(A, 4, dtype=dtype)
    cur[:, :2] = torch.tensor(starts, dtype=dtype)
    cur[:, 2] = 1.0
    vel = torch.zeros(A, 2, dtype=dtype)
    vel[:, 0] = torch.tensor(speeds, dtype=dtype)
    return GuidanceScene(cur, vel, torch.ones(A, dtype=torch.bool), torch.full((A,), 4.5, dtype=dtype),
                 torch.full((A,), 1.8, dtype=dtype), straight_map(dtype) if smap is None else smap, DT)


def constant_velocity(sc: GuidanceScene, T: int = 80, lateral=None) -> torch.Tensor:
    """[1, A, T, 4] straight-line futures of the scene's agents; `lateral` [A] offsets y linearly over T."""
    k = torch.arange(1, T + 1, dtype=sc.current.dtype) * sc.dt
    x = sc.current[:, None, 0] + sc.velocity[:, None, 0] * k
    y = sc.current[:, None, 1].expand(-1, T).clone()
    if lateral is not None:
        y = y + torch.as_tensor(lateral, dtype=y.dtype)[:, None] * (k / k[-1])
    traj = torch.stack([x, y, torch.ones_like(x), torch.zeros_like(x)], -1)
    return traj[None]


def fd_check(fn, traj: torch.Tensor, n: int = 12, h: float = 1e-5, seed: int = 0, rtol: float = 1e-4, atol: float = 1e-7):
    """Compare autograd against central differences at n random coordinates of traj (float64)."""
    t = traj.detach().clone().requires_grad_(True)
    e = fn(t).sum()
    (g,) = torch.autograd.grad(e, t)
    rng = np.random.default_rng(seed)
    flat = t.detach().reshape(-1)
    nz = torch.nonzero(g.reshape(-1)).flatten().numpy()
    pool = nz if len(nz) else np.arange(flat.numel())
    for i in rng.choice(pool, size=min(n, len(pool)), replace=False):
        p, m = flat.clone(), flat.clone()
        p[i] += h
        m[i] -= h
        num = (fn(p.view_as(t)).sum() - fn(m.view_as(t)).sum()) / (2 * h)
        assert abs(float(num) - float(g.reshape(-1)[i])) <= atol + rtol * max(1.0, abs(float(num))), (i, float(num), float(g.reshape(-1)[i]))
    return g


def highway_road():
    """The highway-3lane preset: (lane map, main route edges, its lanes, lane 1 of the first edge)."""
    from networks.lanemap import LaneMap
    from networks.presets import resolve_network
    from networks.routes import main_route, route_lanes

    lm = LaneMap.from_net(resolve_network("highway-3lane"))
    edges = main_route(lm)
    return lm, edges, route_lanes(lm, edges), lm.index[f"{edges[0]}_1"]


def highway_history(lm, lane1, adv_lane, adv_ahead, steps=25, k0=0):
    """Ego on lane 1 at 22 m/s; the adversary `adv_ahead` m ahead on adv_lane at 20 m/s; two bystanders."""
    from sumo_bridge.history import AgentHistory
    from sumo_bridge.states import VehicleStates

    h = AgentHistory(0.1)
    right = lm.right[lane1]
    lanes = np.array([lane1, adv_lane, lane1, right])
    for k in range(k0, k0 + steps):
        t = 0.1 * k
        s = np.array([100.0 + 22.0 * t, 100.0 + adv_ahead + 20.0 * t, 160.0 + 21.0 * t, 90.0 + 22.0 * t])
        xy, hd = lm.to_xy(lanes, s, np.zeros(4))
        h.append(t, VehicleStates(["ego", "adv", "lead", "right"], xy[:, 0], xy[:, 1], hd,
                                  np.array([22.0, 20.0, 21.0, 22.0]), np.zeros(4), np.array([5.176, 4.8, 4.8, 4.8]),
                                  np.array([2.297, 1.9, 1.9, 1.9])))
    return h
