"""`sumo-bridge convert-nuplan`, cropping, bad input (exit 2), --lenient, and `run --network MAP.gpkg@X,Y,R`."""
from __future__ import annotations

import json

import pytest
from shapely.geometry import LineString

from networks.nuplan.testmaps import LAS_VEGAS_ORIGIN, grid_city, straight, straight_builder
from sumo_bridge_cli.main import main

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them

OX, OY = LAS_VEGAS_ORIGIN


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    return grid_city(tmp_path_factory.mktemp("grid") / "grid.gpkg", 2, 2)


def test_convert_with_check_report(tmp_path, capsys):
    gpkg = straight(tmp_path / "map.gpkg")
    out = tmp_path / "out.net.xml"
    assert main(["convert-nuplan", str(gpkg), "-o", str(out), "--check"]) == 0
    cap = capsys.readouterr()
    assert "6 lanes, 3 connections" in cap.out and "PASSED" in cap.out and "[ok] idmap round trip" in cap.out
    assert "convert-nuplan" in cap.err  # the progress bar
    report = json.loads((tmp_path / "out.report.json").read_text())
    assert report["passed"] and report["lanes"] == 6
    for name in ("out.net.xml", "out.idmap.json", "out.drivable.poly.xml"):
        assert (tmp_path / name).is_file()


def test_quiet_has_no_progress_bar(tmp_path, capsys):
    gpkg = straight(tmp_path / "map.gpkg")
    assert main(["convert-nuplan", str(gpkg), "-o", str(tmp_path / "o.net.xml"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_around_and_bbox_crop(grid, tmp_path, capsys):
    whole = tmp_path / "whole.net.xml"
    assert main(["convert-nuplan", str(grid), "-o", str(whole), "--quiet", "--check", "--json"]) == 0
    full = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    assert main(["convert-nuplan", str(grid), "-o", str(tmp_path / "a.net.xml"), "--quiet", "--check", "--json",
                 "--around", f"{OX},{OY},30"]) == 0
    near = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    assert near["passed"] and 0 < near["lanes"] < full["lanes"] and near["connectors"] < full["connectors"]
    assert near["traffic_lights"] == 1 < full["traffic_lights"] == 4
    assert main(["convert-nuplan", str(grid), "-o", str(tmp_path / "b.net.xml"), "--quiet", "--check", "--json",
                 "--bbox", f"{OX - 200},{OY - 50},{OX + 100},{OY + 250}"]) == 0
    box = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    assert box["passed"] and near["lanes"] < box["lanes"] < full["lanes"]
    assert main(["convert-nuplan", str(grid), "-o", str(tmp_path / "c.net.xml"), "--quiet",
                 "--around", "0,0,10"]) == 2
    assert "crop region contains no lanes" in capsys.readouterr().err


def _convert_err(path, capsys, *extra) -> tuple[int, str]:
    rc = main(["convert-nuplan", str(path), "-o", str(path.with_suffix(".net.xml")), "--quiet", *extra])
    return rc, capsys.readouterr().err.strip()


def test_not_a_geopackage(tmp_path, capsys):
    bad = tmp_path / "map.gpkg"
    bad.write_text("not a database")
    rc, err = _convert_err(bad, capsys)
    assert rc == 2 and "is not a GeoPackage" in err and len(err.splitlines()) == 1


def test_missing_layer(tmp_path, capsys):
    b = straight_builder()
    del b.layers["baseline_paths"]
    rc, err = _convert_err(b.write(tmp_path / "map.gpkg"), capsys)
    assert rc == 2 and "missing layer baseline_paths" in err


def test_no_crs_in_meta(tmp_path, capsys):
    rc, err = _convert_err(straight_builder().write(tmp_path / "map.gpkg", meta={"projectedCoordSystem": None}),
                           capsys)
    assert rc == 2 and "layer meta has no projectedCoordSystem" in err


def test_dangling_lane_reference_strict_and_lenient(tmp_path, capsys):
    b = straight_builder()
    conn = b.layers["lane_connectors"][1]
    conn.attrs["entry_lane_fid"] = 9999
    gpkg = b.write(tmp_path / "map.gpkg")
    rc, err = _convert_err(gpkg, capsys)
    assert rc == 2 and f"layer lane_connectors, fid {conn.fid}: dangling entry_lane_fid 9999" in err
    assert main(["convert-nuplan", str(gpkg), "-o", str(tmp_path / "l.net.xml"), "--quiet", "--lenient",
                 "--check"]) == 0
    out = capsys.readouterr().out
    assert "2 connections" in out and f"layer lane_connectors, fid {conn.fid}: dangling entry_lane_fid" in out
    assert "PASSED" in out


def test_zero_length_baseline_strict_and_lenient(tmp_path, capsys):
    b = straight_builder()
    base = next(f for f in b.layers["baseline_paths"] if f.attrs["lane_fid"] is not None)
    lane = base.attrs["lane_fid"]
    base.geom = LineString([(5.0, 0.0), (5.0, 0.0)])
    gpkg = b.write(tmp_path / "map.gpkg")
    rc, err = _convert_err(gpkg, capsys)
    assert rc == 2 and f"layer baseline_paths, fid {base.fid}: zero-length baseline (of lane {lane})" in err
    rc = main(["convert-nuplan", str(gpkg), "-o", str(tmp_path / "l.net.xml"), "--quiet", "--lenient", "--check"])
    out = capsys.readouterr().out
    assert rc == 0 and "5 lanes, 2 connections" in out
    assert f"layer lanes_polygons, fid {lane}: lane has no baseline path" in out  # the cascade is listed
    assert "(lane skipped)" in out


def test_bad_crop_flags(tmp_path, capsys):
    gpkg = straight(tmp_path / "map.gpkg")
    rc, err = _convert_err(gpkg, capsys, "--around", "1,2")
    assert rc == 2 and "--around expects 3" in err
    rc, err = _convert_err(gpkg, capsys, "--bbox", "5,5,1,1")
    assert rc == 2 and "--bbox needs X0 < X1" in err


def test_run_accepts_a_nuplan_network_spec(tmp_path, capsys):
    gpkg = straight(tmp_path / "map.gpkg")
    spec = f"{gpkg}@{OX + 300},{OY},400"
    rc = main(["run", "--network", spec, "--duration", "3", "--density", "3", "-o", str(tmp_path / "runs"),
               "--quiet"])
    assert rc == 0, capsys.readouterr().err
    assert main(["run", "--network", f"{gpkg}@1,2", "--duration", "1", "-o", str(tmp_path / "runs"),
                 "--quiet"]) == 2
