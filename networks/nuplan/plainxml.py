"""nuPlan map -> SUMO plain XML (nodes, edges, connections) for netconvert.

Lane group (roadblock) -> edge ``lg<fid>``; its lanes -> lanes (nuPlan lane_index 0 is leftmost, SUMO
lane 0 rightmost, so SUMO index = n - 1 - rank); baselines -> lane shapes; connectors -> connections
with the connector baseline as internal-lane shape. Junctions are clusters of group ends and starts
joined by connectors; a cluster that touches an intersection is named ``i<fid>`` and, when any of its
connectors has a traffic-light stop line, is a traffic light whose other links are uncontrolled.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from xml.sax.saxutils import quoteattr

import numpy as np
import shapely

from networks.nuplan.model import NuplanMap, Problem


TINY_SHAPE = np.array([[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]])


def edge_id(group: int) -> str:
    return f"lg{group}"


def _fmt(points: np.ndarray) -> str:
    return " ".join(f"{x:.3f},{y:.3f}" for x, y in points)


class _UnionFind:
    def __init__(self, n: int) -> None:
        self.parent = np.arange(n)

    def find(self, a: int) -> int:
        root = a
        while self.parent[root] != root:
            root = self.parent[root]
        while self.parent[a] != root:
            self.parent[a], a = root, self.parent[a]
        return int(root)

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


@dataclass
class PlainNet:
    """The three plain-XML files and how nuPlan ids map onto the SUMO ids they define."""

    files: dict[str, str]
    lane_sumo: dict[int, str]  # nuPlan lane fid -> SUMO lane id
    conn_link: dict[int, tuple[str, int, str, int]]  # connector fid -> (from edge, from lane, to edge, to lane)
    group_edge: dict[int, str]
    intersection_node: dict[int, str]
    tls_nodes: list[str]
    skipped: list[Problem] = field(default_factory=list)


def _node_shape(geom) -> np.ndarray | None:
    """Exterior ring of an intersection polygon (largest part), without the closing point."""
    if geom is None or shapely.is_empty(geom):
        return None
    parts = [p for p in shapely.get_parts(geom) if p.geom_type == "Polygon"]
    if not parts:
        return None
    ring = np.asarray(max(parts, key=lambda p: p.area).exterior.coords)[:-1, :2]
    return ring if len(ring) >= 3 else None


def to_plain(m: NuplanMap, use_intersection_shapes: bool = True) -> PlainNet:
    """Nodes, edges and connections of the map (see the module docstring for the mapping)."""
    groups, inverse = np.unique(m.lane_group, return_inverse=True)
    n_groups = len(groups)
    lanes_of: list[np.ndarray] = [np.flatnonzero(inverse == g) for g in range(n_groups)]
    lanes_of = [rows[np.argsort(m.lane_index[rows])] for rows in lanes_of]  # leftmost first
    pos = m.lane_pos()
    lane_sumo: dict[int, str] = {}
    for g, rows in enumerate(lanes_of):
        n = len(rows)
        for rank, row in enumerate(rows):
            lane_sumo[int(m.lane_fid[row])] = f"{edge_id(int(groups[g]))}_{n - 1 - rank}"
    inter_ids = sorted(m.intersections)
    inter_pos = {fid: k for k, fid in enumerate(inter_ids)}
    uf = _UnionFind(2 * n_groups + len(inter_ids))
    group_of_lane = {int(f): int(inverse[i]) for f, i in pos.items()}
    for ex, en, it in zip(m.conn_exit, m.conn_entry, m.conn_intersection):
        a, b = 2 * group_of_lane[int(ex)] + 1, 2 * group_of_lane[int(en)]
        uf.union(a, b)
        if it >= 0:
            uf.union(a, 2 * n_groups + inter_pos[int(it)])
    roots = np.array([uf.find(k) for k in range(len(uf.parent))])
    # name, place and shape every cluster (= junction)
    ends = np.array([np.mean([m.lane_line[r][-1] for r in rows], axis=0) for rows in lanes_of]).reshape(-1, 2)
    starts = np.array([np.mean([m.lane_line[r][0] for r in rows], axis=0) for rows in lanes_of]).reshape(-1, 2)
    member_xy = np.zeros((len(roots), 2))
    member_xy[0 : 2 * n_groups : 2], member_xy[1 : 2 * n_groups : 2] = starts, ends
    node_name: dict[int, str] = {}
    node_xy: dict[int, np.ndarray] = {}
    node_shape: dict[int, np.ndarray] = {}
    intersection_node: dict[int, str] = {}
    used_inters = {int(it) for it in m.conn_intersection if it >= 0}
    for fid in inter_ids:
        if fid not in used_inters:
            continue
        root = int(roots[2 * n_groups + inter_pos[fid]])
        if root not in node_name:
            node_name[root] = f"i{fid}"
            c = shapely.centroid(m.intersections[fid])
            node_xy[root] = np.array([c.x, c.y])
            shape = _node_shape(m.intersections[fid]) if use_intersection_shapes else None
            if shape is not None:
                node_shape[root] = shape
        intersection_node[fid] = node_name[root]
    # outside intersections the node sits on its shortest connector, with a tiny shape that no lane
    # crosses, so netconvert trims nothing and the connectors alone bridge the gap
    anchor: dict[int, np.ndarray] = {}
    order = np.argsort([_length(line) for line in m.conn_line])
    for i in order[::-1]:
        root = int(roots[2 * group_of_lane[int(m.conn_exit[i])] + 1])
        line = m.conn_line[i]
        p, u = _point_at(line, 0.5 * _length(line))
        half = 0.5 * m.lane_width[pos[int(m.conn_exit[i])]]
        anchor[root] = p + half * np.array([-u[1], u[0]])  # on a lane border: no lane's extension reaches it
    k = 0
    for root in np.unique(roots[: 2 * n_groups]):
        root = int(root)
        if root not in node_name:
            node_name[root] = f"n{k}"
            k += 1
            if root in anchor:
                node_xy[root] = anchor[root]
                node_shape[root] = anchor[root] + TINY_SHAPE
            else:
                node_xy[root] = member_xy[: 2 * n_groups][roots[: 2 * n_groups] == root].mean(axis=0)
    signal_roots = {
        int(roots[2 * group_of_lane[int(ex)] + 1])
        for ex, stops in zip(m.conn_exit, m.conn_stop_lines)
        if stops
    }
    skipped: list[Problem] = []
    node_lines = []
    for root, name in node_name.items():
        kind = "traffic_light" if root in signal_roots else "priority"
        xy = node_xy[root]
        shape = f' shape="{_fmt(node_shape[root])}"' if root in node_shape else ""
        node_lines.append(f'  <node id="{name}" x="{xy[0]:.3f}" y="{xy[1]:.3f}" type="{kind}"{shape}/>')
    edge_lines = []
    group_edge: dict[int, str] = {}
    has_out: set[int] = {group_of_lane[int(ex)] for ex in m.conn_exit}
    dead_ends = []
    for g, rows in enumerate(lanes_of):
        gid = int(groups[g])
        frm, to = node_name[int(roots[2 * g])], node_name[int(roots[2 * g + 1])]
        if frm == to:
            skipped.append(Problem("lane_groups_polygons", gid, f"starts and ends at the same junction {frm}"))
            for row in rows:
                lane_sumo.pop(int(m.lane_fid[row]), None)
            continue
        eid = edge_id(gid)
        group_edge[gid] = eid
        n = len(rows)
        longest = max(rows, key=lambda r: _length(m.lane_line[r]))
        speed = float(np.max(m.lane_speed[rows]))
        lane_xml = [  # SUMO index order: rightmost (the last nuPlan rank) first
            f'    <lane index="{k}" speed="{m.lane_speed[row]:.3f}" width="{m.lane_width[row]:.3f}" '
            f'shape="{_fmt(m.lane_line[row])}"/>'
            for k, row in enumerate(rows[::-1])
        ]
        edge_lines.append(
            f'  <edge id="{eid}" from="{frm}" to="{to}" numLanes="{n}" speed="{speed:.3f}" priority="{n}" '
            f'spreadType="center" shape="{_fmt(m.lane_line[longest])}">\n' + "\n".join(lane_xml) + "\n  </edge>"
        )
        if g not in has_out:
            dead_ends.append(eid)
    conn_lines = []
    conn_link: dict[int, tuple[str, int, str, int]] = {}
    for i, fid in enumerate(m.conn_fid):
        ex, en = int(m.conn_exit[i]), int(m.conn_entry[i])
        if ex not in lane_sumo or en not in lane_sumo:
            skipped.append(Problem("lane_connectors", int(fid), "its lane group was skipped"))
            continue
        fe, fl = lane_sumo[ex].rsplit("_", 1)
        te, tl = lane_sumo[en].rsplit("_", 1)
        node_root = int(roots[2 * group_of_lane[ex] + 1])
        extra = ' uncontrolled="true"' if node_root in signal_roots and not m.conn_stop_lines[i] else ""
        width = 0.5 * (m.lane_width[pos[ex]] + m.lane_width[pos[en]])
        conn_lines.append(
            f'  <connection from="{fe}" to="{te}" fromLane="{fl}" toLane="{tl}" speed="{m.conn_speed[i]:.3f}" '
            f'width="{width:.3f}" shape="{_fmt(m.conn_line[i])}"{extra}/>'
        )
        conn_link[int(fid)] = (fe, int(fl), te, int(tl))
    conn_lines.extend(f"  <connection from={quoteattr(e)}/>" for e in dead_ends)
    return PlainNet(
        files={
            "map.nod.xml": "<nodes>\n" + "\n".join(node_lines) + "\n</nodes>\n",
            "map.edg.xml": "<edges>\n" + "\n".join(edge_lines) + "\n</edges>\n",
            "map.con.xml": "<connections>\n" + "\n".join(conn_lines) + "\n</connections>\n",
        },
        lane_sumo=lane_sumo,
        conn_link=conn_link,
        group_edge=group_edge,
        intersection_node=intersection_node,
        tls_nodes=sorted(node_name[r] for r in signal_roots),
        skipped=skipped,
    )


def _point_at(line: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit direction at arc length s."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    t = (s - cum[i]) / max(seg[i], 1e-9)
    d = line[i + 1] - line[i]
    return line[i] + t * d, d / max(seg[i], 1e-9)


def _length(line: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum())
