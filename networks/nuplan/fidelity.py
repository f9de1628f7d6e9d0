"""Fidelity of a converted net against its nuPlan map: the checks behind ``convert-nuplan --check``.

- every nuPlan lane and connector maps to a SUMO lane / connection, and no SUMO lane or connection
  between normal lanes is invented;
- SUMO lane shapes lie within SHAPE_TOL of their baselines (SUMO's lanes are the parts outside
  junctions) and their lengths are within LENGTH_TOL of the baseline stretch they cover, so ends that
  junctions trim are set aside (netconvert gives all lanes of an edge one length: shapes are compared);
- left/right neighbours are preserved; SUMO routes from every exit lane to the entry lane nuPlan
  connects it to; the id map read back from disk round-trips in both directions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

from networks.lanemap import LaneMap
from networks.nuplan.idmap import IdMap, idmap_path
from networks.nuplan.model import NuplanMap, linestrings

SHAPE_TOL = 0.1  # m
LENGTH_TOL = 0.01  # relative
SAMPLE = 1.0  # m between the SUMO shape points compared with a baseline


def _densify(line: np.ndarray, step: float) -> np.ndarray:
    seg = np.diff(line, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / step).astype(int))
    t = np.concatenate([np.arange(k) / k for k in n])
    base = np.repeat(line[:-1], n, axis=0) + t[:, None] * np.repeat(seg, n, axis=0)
    return np.vstack([base, line[-1:]])


def _deviation(lines_a: list[np.ndarray], lines_b: list[np.ndarray]) -> np.ndarray:
    """Per pair: the largest distance of a (densified) point of a from polyline b."""
    if not lines_a:
        return np.zeros(0)
    pts = [_densify(a, SAMPLE) for a in lines_a]
    owner = np.repeat(np.arange(len(pts)), [len(p) for p in pts])
    allp = shapely.points(np.concatenate(pts))
    d = shapely.distance(allp, linestrings(lines_b)[owner])
    out = np.zeros(len(pts))
    np.maximum.at(out, owner, d)
    return out


def _internal_chain(lm: LaneMap, via: int) -> list[int]:
    chain = [via]
    while lm.is_internal[chain[-1]] and lm.successors[chain[-1]].size and len(chain) < 8:
        nxt = int(lm.successors[chain[-1]][0])
        if not lm.is_internal[nxt]:
            break
        chain.append(nxt)
    return chain


def _reaches(lm: LaneMap, a: int, b: int) -> bool:
    """Whether lane b follows lane a through junction-internal lanes only."""
    stack, seen = [int(s) for s in lm.successors[a]], set()
    while stack:
        j = stack.pop()
        if j == b:
            return True
        if j in seen or not lm.is_internal[j]:
            continue
        seen.add(j)
        stack.extend(int(s) for s in lm.successors[j])
    return False


def fidelity_report(m: NuplanMap, net: Path, ids: IdMap | None = None, skipped: list[str] | None = None) -> dict:
    """All checks; ``passed`` is true when every one holds."""
    from networks.nuplan.convert import sumo_connections  # noqa: PLC0415

    lm = LaneMap.from_net(net)
    on_disk = IdMap.load(idmap_path(net))
    ids = ids or on_disk
    lane_rows = [i for i, f in enumerate(m.lane_fid) if ids.lanes.get(int(f)) in lm.index]
    conn_ok = [i for i, f in enumerate(m.conn_fid)
               if int(f) in ids.connectors and ids.connectors[int(f)].via in lm.index]
    sumo_idx = np.array([lm.index[ids.lanes[int(m.lane_fid[i])]] for i in lane_rows], dtype=np.intp)
    # shapes and lengths
    sumo_lines = [lm.centerline(int(k)) for k in sumo_idx]
    base_lines = [m.lane_line[i] for i in lane_rows]
    dev = _deviation(sumo_lines, base_lines)
    bases = linestrings(base_lines) if base_lines else np.array([])
    s0 = shapely.line_locate_point(bases, shapely.points(np.array([ln[0] for ln in sumo_lines]).reshape(-1, 2)))
    s1 = shapely.line_locate_point(bases, shapely.points(np.array([ln[-1] for ln in sumo_lines]).reshape(-1, 2)))
    covered = np.maximum(s1 - s0, 1e-9)
    rel = np.abs(lm.length[sumo_idx] - covered) / covered if len(sumo_idx) else np.zeros(0)
    trimmed = (s0 + shapely.length(bases) - s1) if len(sumo_idx) else np.zeros(0)
    # connector shapes (informational: junction shapes may add a piece where they trim lanes)
    conn_dev = _deviation([np.vstack([lm.centerline(k) for k in _internal_chain(lm, lm.index[ids.connectors[int(
        m.conn_fid[i])].via])]) for i in conn_ok], [m.conn_line[i] for i in conn_ok])
    # adjacency
    fid_to_sumo = {int(m.lane_fid[i]): int(lm.index[ids.lanes[int(m.lane_fid[i])]]) for i in lane_rows}
    slot = {(int(m.lane_group[i]), int(m.lane_index[i])): int(m.lane_fid[i]) for i in lane_rows}
    adjacency_errors = []
    for (g, k), fid in slot.items():
        want_left = fid_to_sumo.get(slot.get((g, k - 1), -1), -1)
        want_right = fid_to_sumo.get(slot.get((g, k + 1), -1), -1)
        me = fid_to_sumo[fid]
        if int(lm.left[me]) != want_left or int(lm.right[me]) != want_right:
            adjacency_errors.append(fid)
    # routes
    unrouted = []
    for i, fid in enumerate(m.conn_fid):
        a, b = fid_to_sumo.get(int(m.conn_exit[i])), fid_to_sumo.get(int(m.conn_entry[i]))
        if a is None or b is None or not _reaches(lm, a, b):
            unrouted.append(int(fid))
    extra = sorted(f"{a}->{b}" for a, b in sumo_connections(net) if (a, b) not in ids.pair_to_connector)
    # id map round trip (the copy on disk)
    round_trip = all(on_disk.nuplan_of(s) == ("lane", f) for f, s in on_disk.lanes.items())
    round_trip &= all(on_disk.nuplan_of(c.via) == ("connector", f) and on_disk.pair_to_connector[c.from_lane, c.to_lane]
                      == f for f, c in on_disk.connectors.items())
    normal = [lid for lid, internal in zip(lm.lane_ids, lm.is_internal) if not internal]
    invented = [lid for lid in normal if lid not in on_disk.sumo_lane_to_nuplan]
    round_trip &= not invented and on_disk.lanes == ids.lanes
    checks = {
        "every_lane_mapped": len(lane_rows) == m.n_lanes,
        "every_connector_mapped": len(conn_ok) == m.n_connectors and not extra,
        "shapes_within_tol": bool(np.all(dev <= SHAPE_TOL)),
        "lengths_within_tol": bool(np.all(rel <= LENGTH_TOL)),
        "adjacency_preserved": not adjacency_errors,
        "routes_between_connected_lanes": not unrouted,
        "idmap_round_trip": bool(round_trip),
    }

    def worst(values: np.ndarray, fids: np.ndarray) -> dict:
        if not len(values):
            return {"value": 0.0, "fid": None}
        j = int(np.argmax(values))
        return {"value": float(values[j]), "fid": int(fids[j])}

    lane_fids = m.lane_fid[lane_rows] if lane_rows else np.zeros(0, dtype=int)
    return {
        "map": m.source,
        "net": str(net),
        "crs": m.crs,
        "lanes": m.n_lanes,
        "connectors": m.n_connectors,
        "mapped_lanes": len(lane_rows),
        "mapped_connectors": len(conn_ok),
        "signalised_connectors": int(sum(bool(s) for s in m.conn_stop_lines)),
        "traffic_lights": len({c.tl for c in ids.connectors.values() if c.tl}),
        "shape_max_dev_m": worst(dev, lane_fids),
        "shape_mean_dev_m": float(dev.mean()) if len(dev) else 0.0,
        "length_max_rel_err": worst(rel, lane_fids),
        "trimmed_max_m": worst(trimmed, lane_fids),
        "connector_shape_max_dev_m": worst(conn_dev, m.conn_fid[conn_ok] if conn_ok else np.zeros(0, dtype=int)),
        "adjacency_errors": adjacency_errors[:20],
        "unrouted_connectors": unrouted[:20],
        "extra_sumo_connections": extra[:20],
        "invented_sumo_lanes": invented[:20],
        "checks": checks,
        "passed": all(checks.values()),
        "skipped": list(skipped or []),
        "notes": list(m.notes),
    }


def format_report(r: dict) -> str:
    """The report as a short human-readable block."""
    lines = [
        f"fidelity of {r['net']} against {r['map']} ({r['crs']})",
        f"  lanes       {r['mapped_lanes']}/{r['lanes']} mapped",
        f"  connectors  {r['mapped_connectors']}/{r['connectors']} mapped, {r['signalised_connectors']} signalised, "
        f"{r['traffic_lights']} traffic lights",
        f"  shape       max {r['shape_max_dev_m']['value']:.3f} m (lane {r['shape_max_dev_m']['fid']}), "
        f"mean {r['shape_mean_dev_m']:.3f} m, tolerance {SHAPE_TOL} m",
        f"  length      max {100 * r['length_max_rel_err']['value']:.3f} % (lane {r['length_max_rel_err']['fid']}), "
        f"tolerance {100 * LENGTH_TOL:.0f} %; ends trimmed by junctions up to {r['trimmed_max_m']['value']:.2f} m",
        f"  connectors  shape max {r['connector_shape_max_dev_m']['value']:.3f} m from their baselines",
    ]
    for name, ok in r["checks"].items():
        lines.append(f"  [{'ok' if ok else 'FAIL'}] {name.replace('_', ' ')}")
    for key in ("adjacency_errors", "unrouted_connectors", "extra_sumo_connections", "invented_sumo_lanes"):
        if r[key]:
            lines.append(f"  {key.replace('_', ' ')}: {', '.join(map(str, r[key]))}")
    if r["skipped"]:
        lines.append(f"  skipped ({len(r['skipped'])}):")
        lines.extend(f"    {s}" for s in r["skipped"])
    lines.extend(f"  note: {n}" for n in r["notes"])
    lines.append("  PASSED" if r["passed"] else "  FAILED")
    return "\n".join(lines)
