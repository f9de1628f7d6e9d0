"""Watching a run again in sumo-gui, exactly as it happened, from the FCD output it keeps.

SUMO's own fcd-replay device (`--device.fcd-replay.files`, SUMO >= 1.20) builds every vehicle of an FCD
file with its route (the edges it visited) and its exact departure (time, lane, position, speed) and
moves it along the recorded trajectory each step, so no TraCI and no Python loop are needed to watch.
`write_replay(RUN)` writes next to fcd.xml what that needs: a .sumocfg (network, vTypes, the FCD,
insertion checks off so every recorded vehicle enters at its recorded place, the time span) and a
sumo-gui view file (real-time delay, viewport on the ego's start). Roles get the renders' colours.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from networks.errors import UserError
from networks.files import check_xml, file_error, reading
from networks.sumo_tools import find_tool, tool_env
from sumo_bridge.runlog import ROLE_ADVERSARY, ROLE_EGO, RunLog

CONFIG, TYPES, VIEW, ADV_FCD = "replay.sumocfg", "replay.types.add.xml", "replay.view.xml", "replay.fcd.xml"
ADV_TYPE = "replay.adversary"
COLOURS = {"ego": "21,96,255", "adversary": "224,22,43", "background": "110,106,125"}  # the renders' roles
GHOST_PREFIX = "ghost."
FCD, FCD_HINT = "FCD file", "re-run the scenario"


@dataclass
class ReplayFiles:
    """What `write_replay` wrote, and the commands that play it."""

    config: Path
    view: Path
    fcd: Path
    net: Path
    begin: float
    end: float

    def command(self, gui: bool = True) -> list[str]:
        """sumo-gui (or headless sumo) on the replay config; the view file only matters to the GUI."""
        return [find_tool("sumo-gui" if gui else "sumo"), "-c", str(self.config)]

    def shell_command(self) -> str:
        """The GUI command as one line to paste (the binary by name when it is on PATH)."""
        exe = "sumo-gui"
        return " ".join([exe, "-c", _quote(str(self.config))])


def _quote(arg: str) -> str:
    return arg if re.fullmatch(r"[\w./:=+-]+", arg) else "'" + arg.replace("'", "'\\''") + "'"


# --- reading FCD ----------------------------------------------------------------------------

def _records(path: str | Path, attrs: list[str]):
    """(time, vehicle record) pairs of an FCD file via sumolib's line-based parser (attributes in SUMO's
    order; a full DOM parse is ten times slower on a 5 MB file)."""
    import sumolib  # noqa: PLC0415

    with reading(path, FCD, FCD_HINT):
        yield from sumolib.xml.parse_fast_nested(str(path), "timestep", ["time"], "vehicle", attrs)


def parse_fcd(path: str | Path) -> tuple[np.ndarray, dict[str, str]]:
    """(timestep times [S], {vehicle id: vType}) of an FCD file, ghosts excluded; parsed with sumolib."""
    import sumolib  # noqa: PLC0415

    check_xml(path, "fcd-export", FCD, FCD_HINT)  # the line parser below would take a truncated file as whole
    with reading(path, FCD, FCD_HINT):
        times = [float(ts.time) for ts in sumolib.xml.parse_fast(str(path), "timestep", ["time"])]
    types: dict[str, str] = {}
    for _, v in _records(path, ["id", "type"]):
        if not v.id.startswith(GHOST_PREFIX):
            types.setdefault(v.id, v.type)
    return np.asarray(times), types


# --- writing the replay ---------------------------------------------------------------------

def _vtypes(run_dir: Path, log: RunLog, types: dict[str, str]) -> list[str]:
    """vType elements for every type in the FCD: from the run's routes.rou.xml when it is there,
    otherwise sized from the run log; recoloured by role, plus a clone for the adversary."""
    import sumolib  # noqa: PLC0415

    by_id: dict[str, dict[str, str]] = {}
    routes = run_dir / "routes.rou.xml"
    if routes.is_file():
        with reading(routes, "route file", FCD_HINT):
            for vt in sumolib.xml.parse(str(routes), "vType"):
                by_id[vt.id] = dict(vt.getAttributes())
    index = {str(a): i for i, a in enumerate(log.agent_ids)}
    role_of_type: dict[str, str] = {}
    for vid, t in types.items():
        i = index.get(vid)
        role = "ego" if i is not None and log.role[i] == ROLE_EGO else "background"
        role_of_type.setdefault(t, role)
        if t not in by_id:
            by_id[t] = {"id": t, **({"length": f"{log.length[i]:.3f}", "width": f"{log.width[i]:.3f}"}
                                    if i is not None else {})}
    for t, role in role_of_type.items():
        by_id[t]["color"] = COLOURS[role]
    adv = [str(a) for a in log.agent_ids[log.role == ROLE_ADVERSARY]]
    if adv and types.get(adv[0]) in by_id:
        by_id[ADV_TYPE] = {**by_id[types[adv[0]]], "id": ADV_TYPE, "color": COLOURS["adversary"]}
    return [f"    <vType {' '.join(f'{k}={quoteattr(str(v))}' for k, v in attrs.items())}/>"
            for t, attrs in by_id.items() if t in role_of_type or t == ADV_TYPE]


def _adversary_fcd(src: Path, dst: Path, adv_ids: set[str]) -> None:
    """Copy the FCD, giving the adversary the recoloured clone type (one pass, line by line)."""
    pat = re.compile(r'(<vehicle id="([^"]+)".*?type=")([^"]*)(")')
    with open(src, encoding="utf-8") as fin, open(dst, "w", encoding="utf-8") as fout:
        try:
            for line in fin:
                m = pat.search(line)
                if m and m.group(2) in adv_ids:
                    line = line[: m.start(3)] + ADV_TYPE + line[m.end(3):]
                fout.write(line)
        except UnicodeDecodeError as err:  # write errors stay OSErrors: the caller names the output folder
            raise file_error(src, FCD, err, FCD_HINT) from None


def _rel(path: Path, base: Path) -> str:
    """Relative to the config's folder for files inside it (the run directory stays movable), else absolute."""
    path, base = path.resolve(), base.resolve()
    return str(path.relative_to(base)) if path.is_relative_to(base) else str(path)


def write_replay(run_dir: str | Path, out_dir: str | Path | None = None) -> ReplayFiles:
    """Write the replay config for RUN into `out_dir` (default: the run directory itself)."""
    from scenarios.render.data import check_run_dir, read_log, read_result, run_network  # noqa: PLC0415

    run = check_run_dir(run_dir)
    fcd = run / "fcd.xml"
    if not fcd.is_file():
        raise UserError(f"{run} has no fcd.xml to replay")
    result = read_result(run)
    net = run_network(result, run / "result.json")
    log = read_log(run / "runlog.npz")[0]
    times, types = parse_fcd(fcd)
    if not len(times):
        raise UserError(f"{fcd} holds no time steps")
    out = Path(out_dir) if out_dir is not None else run
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"cannot write replay files to {out}: {err.strerror or err}") from err
    step = float(result.get("config", {}).get("step_length", log.dt))
    adv_ids = {str(a) for a in log.agent_ids[log.role == ROLE_ADVERSARY]}
    try:
        (out / TYPES).write_text("<additional>\n" + "\n".join(_vtypes(run, log, types)) + "\n</additional>\n")
        if adv_ids:
            _adversary_fcd(fcd, out / ADV_FCD, adv_ids)
            fcd = out / ADV_FCD
        e = log.ego_index
        ok = np.flatnonzero(np.isfinite(log.x[:, e]))
        cx, cy = (float(log.x[ok[0], e]), float(log.y[ok[0], e])) if len(ok) else (0.0, 0.0)
        (out / VIEW).write_text(
            "<viewsettings>\n"
            f'    <delay value="{1000.0 * step:g}"/>\n'  # real time
            f'    <viewport zoom="600" x="{cx:.2f}" y="{cy:.2f}"/>\n'
            "</viewsettings>\n")
        begin, end = float(times[0]), float(times[-1]) + step  # the device moves vehicles before each step
        (out / CONFIG).write_text(f"""<configuration>
    <input>
        <net-file value={quoteattr(_rel(net, out))}/>
        <additional-files value={quoteattr(TYPES)}/>
    </input>
    <time>
        <begin value="{begin:g}"/>
        <end value="{end:g}"/>
        <step-length value="{step:g}"/>
    </time>
    <processing>
        <insertion-checks value="none"/>
        <eager-insert value="true"/>
        <collision.action value="none"/>
        <time-to-teleport value="-1"/>
    </processing>
    <fcd_replay_device>
        <device.fcd-replay.files value={quoteattr(_rel(fcd, out))}/>
    </fcd_replay_device>
    <report>
        <no-warnings value="true"/>
        <no-step-log value="true"/>
    </report>
    <gui_only>
        <gui-settings-file value={quoteattr(VIEW)}/>
        <start value="true"/>
    </gui_only>
</configuration>
""")
    except OSError as err:
        raise UserError(f"cannot write replay files to {out}: {err.strerror or err}") from err
    return ReplayFiles(out / CONFIG, out / VIEW, fcd, net, begin, end)


# --- playing it -----------------------------------------------------------------------------

def have_display() -> bool:
    """Whether sumo-gui can open a window here (X11/Wayland on Linux; assumed on macOS and Windows)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def launch(files: ReplayFiles) -> int:
    """Open the replay in sumo-gui and wait for the window to close."""
    if not have_display():
        raise UserError("no display for sumo-gui (DISPLAY is not set); run the printed command where there is one")
    return subprocess.call(files.command(gui=True), env=tool_env())


def replay_headless(files: ReplayFiles, out: Path, until: float | None = None, timeout: float = 120.0) -> Path:
    """Play the replay in headless sumo (up to `until` seconds), writing its FCD to `out`: a check that
    SUMO loads the config and every vehicle, comparable with the run's own fcd.xml."""
    cmd = files.command(gui=False) + ["--fcd-output", str(out)]
    if until is not None:
        cmd += ["--end", f"{until:g}"]
    proc = subprocess.run(cmd, env=tool_env(), capture_output=True, text=True, timeout=timeout, check=False)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        raise RuntimeError(f"sumo failed on {files.config} (exit {proc.returncode}): {' / '.join(tail)}")
    return out


def fcd_positions(path: str | Path) -> dict[tuple[float, str], tuple[float, float]]:
    """{(time, vehicle id): (x, y)} of an FCD file (front-bumper positions, as SUMO writes them)."""
    return {(round(float(ts.time), 3), v.id): (float(v.x), float(v.y)) for ts, v in _records(path, ["id", "x", "y"])}


@dataclass
class ReplayCheck:
    vehicles: int  # vehicles of the run found in the replay
    missing: list[str]  # vehicles of the run the replay never showed
    records: int  # (time, vehicle) records compared
    max_error_m: float  # largest position difference over them


def check_replay(files: ReplayFiles, original: str | Path, until: float | None = None) -> ReplayCheck:
    """Replay headless and compare every (time, vehicle) position with the run's own FCD."""
    with tempfile.TemporaryDirectory(prefix="sumo-bridge-replay-") as tmp:
        got = fcd_positions(replay_headless(files, Path(tmp) / "fcd.xml", until))
    want = {k: v for k, v in fcd_positions(original).items()
            if (until is None or k[0] < until - 1e-9) and not k[1].startswith(GHOST_PREFIX)}
    common = [k for k in want if k in got]
    err = np.array([np.hypot(want[k][0] - got[k][0], want[k][1] - got[k][1]) for k in common])
    ids_want, ids_got = {k[1] for k in want}, {k[1] for k in got}
    return ReplayCheck(len(ids_want & ids_got), sorted(ids_want - ids_got), len(common),
                       float(err.max()) if len(err) else 0.0)
