"""nuPlan map conversion on the five test maps: real GeoPackages (the writer), real netconvert."""
from __future__ import annotations

import numpy as np
import pytest

from networks.nuplan.convert import convert
from networks.nuplan.fidelity import SHAPE_TOL
from networks.nuplan.idmap import IdMap
from networks.nuplan.testmaps import LAS_VEGAS_ORIGIN, TEST_MAPS

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them

OX, OY = LAS_VEGAS_ORIGIN


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    """Every test map written and converted once, with the fidelity report."""
    root = tmp_path_factory.mktemp("nuplan")
    out = {}
    for name, write in TEST_MAPS.items():
        gpkg = write(root / f"{name}.gpkg")
        out[name] = convert(gpkg, root / f"{name}.net.xml", check=True, progress=False)
    return out


@pytest.mark.parametrize("name", list(TEST_MAPS))
def test_fidelity_checks_pass(converted, name):
    conv = converted[name]
    r = conv.report
    assert r["passed"], r["checks"]
    assert r["mapped_lanes"] == r["lanes"] == conv.map.n_lanes > 0
    assert r["mapped_connectors"] == r["connectors"] == conv.map.n_connectors > 0
    assert r["shape_max_dev_m"]["value"] <= SHAPE_TOL
    assert r["length_max_rel_err"]["value"] <= 0.01
    assert not r["extra_sumo_connections"] and not r["invented_sumo_lanes"]
    assert conv.skipped == []


@pytest.mark.parametrize("name", list(TEST_MAPS))
def test_closed_loop_idm_without_collision(converted, name, tmp_path):
    from scenarios.scene_config import SceneConfig
    from scenarios.closed_loop import RunSetup, run
    from scenarios.scene import SceneWorld

    scn = SceneConfig(network=str(converted[name].net), duration=8.0, density=4.0, ego_start=30.0)
    res = run(RunSetup(SceneWorld.of(scn), "idm", progress=False), tmp_path).result
    assert res["metrics"]["collisions"] == []
    assert res["duration_s"] > 5.0, res["end_reason"]


def test_lane_index_order_and_id_map_round_trip(converted):
    conv = converted["straight"]
    m, ids = conv.map, IdMap.load(conv.idmap)
    for fid, idx in zip(m.lane_fid, m.lane_index):
        edge, sumo_idx = ids.lanes[int(fid)].rsplit("_", 1)
        assert int(sumo_idx) == 2 - int(idx)  # nuPlan 0 = leftmost, SUMO 0 = rightmost
        assert ids.nuplan_of(ids.lanes[int(fid)]) == ("lane", int(fid))
    for fid, link in ids.connectors.items():
        assert ids.nuplan_of(link.via) == ("connector", fid)
        assert ids.pair_to_connector[link.from_lane, link.to_lane] == fid
    np.testing.assert_allclose(m.lane_width, 3.5, atol=0.01)  # from the (shared) boundaries


def test_coordinates_are_the_maps_utm_metres(converted):
    """SUMO shapes equal the baselines projected with pyproj; the net records the projection."""
    import libsumo
    import pyogrio.raw
    import shapely
    from pyproj import Transformer

    conv = converted["curved"]
    info, fids, wkb, data = pyogrio.raw.read(conv.map.source, layer="baseline_paths", return_fids=True)
    lane_col = data[list(info["fields"]).index("lane_fid")]
    row = int(np.flatnonzero(np.isfinite(lane_col.astype(float)))[0])
    lonlat = np.asarray(shapely.from_wkb(wkb[row]).coords)
    assert -116 < lonlat[0, 0] < -114 and 35 < lonlat[0, 1] < 37  # stored in lon/lat
    fwd = Transformer.from_crs("EPSG:4326", "EPSG:32611", always_xy=True)
    x, y = fwd.transform(lonlat[:, 0], lonlat[:, 1])
    from networks.lanemap import LaneMap

    lm = LaneMap.from_net(conv.net)
    shape = lm.centerline(lm.index[conv.ids.lanes[int(lane_col[row])]])
    np.testing.assert_allclose(shape[0], [x[0], y[0]], atol=0.01)
    np.testing.assert_allclose(shape[-1], [x[-1], y[-1]], atol=0.01)
    text = conv.net.read_text()[:4000]
    assert "+proj=utm +zone=11" in text
    libsumo.start(["sumo", "-n", str(conv.net), "--no-step-log", "--no-warnings"])
    try:
        lon, lat = libsumo.simulation.convertGeo(float(x[0]), float(y[0]))
    finally:
        libsumo.close()
    assert abs(lon - lonlat[0, 0]) < 1e-6 and abs(lat - lonlat[0, 1]) < 1e-6


def test_signalised_links_are_settable_per_step(converted):
    """Connectors with stop lines -> links of one traffic light; the bridge can set their states."""
    import libsumo

    conv = converted["intersection"]
    ids, m = conv.ids, conv.map
    signalised = {int(f) for f, s in zip(m.conn_fid, m.conn_stop_lines) if s}
    assert len(signalised) == 12 and len(ids.connectors) == 16
    tls = {ids.connectors[f].tl for f in signalised}
    assert tls == {ids.intersections[next(iter(m.intersections))]}
    assert all(ids.connectors[f].tl == "" for f in set(ids.connectors) - signalised)  # right turns
    tl = tls.pop()
    libsumo.start(["sumo", "-n", str(conv.net), "--no-step-log", "--no-warnings"])
    try:
        assert libsumo.trafficlight.getIDList() == (tl,)
        n = len(libsumo.trafficlight.getRedYellowGreenState(tl))
        assert sorted(ids.connectors[f].link_index for f in signalised) == list(range(n))
        controlled = libsumo.trafficlight.getControlledLinks(tl)
        for f in signalised:
            c = ids.connectors[f]
            assert controlled[c.link_index][0][:2] == (c.from_lane, c.to_lane)
        for step in range(3):  # per step: green for one connector, red for the rest
            f = sorted(signalised)[step]
            state = ["r"] * n
            state[ids.connectors[f].link_index] = "G"
            libsumo.trafficlight.setRedYellowGreenState(tl, "".join(state))
            libsumo.simulation.step()
            assert libsumo.trafficlight.getRedYellowGreenState(tl) == "".join(state)
    finally:
        libsumo.close()


def test_connector_speed_falls_back_to_neighbours(converted):
    m = converted["intersection"].map
    unsignalised = [i for i, s in enumerate(m.conn_stop_lines) if not s]  # written without a speed limit
    assert unsignalised
    np.testing.assert_allclose(m.conn_speed[unsignalised], 13.4)
    left = [i for i, s in enumerate(m.conn_stop_lines) if s and m.conn_speed[i] < 10]
    np.testing.assert_allclose(m.conn_speed[left], 8.0)


def test_merges_and_lane_ends_keep_their_shapes(converted):
    """On-ramp: the acceleration lane merges; lane drop: the dropped lane ends 30 m early in SUMO too."""
    from networks.lanemap import LaneMap

    conv = converted["lanedrop"]
    lm = LaneMap.from_net(conv.net)
    rightmost = lm.index[conv.ids.lanes[int(conv.map.lane_fid[2])]]
    assert lm.centerline(rightmost)[-1][0] == pytest.approx(OX + 270.0, abs=0.01)
    ramp = converted["onramp"]
    lm = LaneMap.from_net(ramp.net)
    merge_targets = [link.to_lane for link in ramp.ids.connectors.values()]
    assert len(merge_targets) - len(set(merge_targets)) == 1  # the acceleration lane merges into lane 0
    assert max(len(lm.lanes_of(e)) for e in {lid.rsplit("_", 1)[0] for lid in ramp.ids.lanes.values()}) == 4


def test_drivable_area_beside_the_net_reaches_lanemap(converted):
    from networks.lanemap import LaneMap

    conv = converted["straight"]
    assert conv.drivable.is_file() and "drivable" in conv.drivable.read_text()
    lm = LaneMap.from_net(conv.net)
    carpark, road, outside = [OX + 130, OY + 40], [OX + 130, OY - 2], [OX + 130, OY + 10]
    d = lm.signed_distance_to_road(np.array([carpark, road, outside]))
    assert d[0] > 15 and d[1] > 0 and d[2] < 0


def test_network_spec_converts_once_and_caches(tmp_path):
    from networks.nuplan import spec
    from networks.nuplan.testmaps import straight
    from networks.presets import resolve_network

    gpkg = straight(tmp_path / "map.gpkg")
    calls = []
    real = spec.cached_build

    def counting(kind, params, version, filename, build):
        return real(kind, params, version, filename, lambda d: (calls.append(1), build(d)))

    spec.cached_build = counting
    try:
        first = resolve_network(f"{gpkg}@{OX + 300},{OY},150")
        again = resolve_network(f"{gpkg}@{OX + 300},{OY},150")
    finally:
        spec.cached_build = real
    assert first == again and first.is_file() and calls == [1]
    assert first.with_name("map.idmap.json").is_file() and first.with_name("map.drivable.poly.xml").is_file()
    whole = resolve_network(str(gpkg))
    assert whole != first and whole.is_file()
