"""Renders: sizes, frames that change, the ego's colour where the ego is, overlays, plots, bad input."""
from __future__ import annotations

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from PIL import Image

from scenarios.render import DEFAULT_STYLE, FrameRenderer, frame_steps, load_run, plots, render_run
from scenarios.render.camera import follow
from sumo_bridge_cli.main import main
from tests.render_helpers import make_run, with_adversary
from .cli_helpers import one_line_error

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them

S = DEFAULT_STYLE


def _rgb(colour: str) -> np.ndarray:
    return np.round(255 * np.array(to_rgb(colour)))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("render-run"))


@pytest.fixture(scope="module")
def adv_run(run_dir, tmp_path_factory):
    return with_adversary(run_dir, tmp_path_factory.mktemp("render-adv") / "run", k=30)


def _colour_near(img: np.ndarray, px: np.ndarray, colour: str, radius: int = 2, tol: float = 12.0) -> bool:
    c, r = int(round(px[0])), int(round(px[1]))
    patch = img[max(r - radius, 0): r + radius + 1, max(c - radius, 0): c + radius + 1].astype(float)
    return bool((np.abs(patch - _rgb(colour)).max(-1) <= tol).any())


def test_png_has_the_style_size_and_the_ego_colour_at_the_ego(run_dir, tmp_path, capsys):
    out = tmp_path / "frame.png"
    assert main(["render", str(run_dir), "-o", str(out), "--at", "3.0"]) == 0
    assert "wrote" in capsys.readouterr().out
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (S.height_px, S.width_px, 3)
    view = load_run(run_dir)
    k, e = view.frame_at(3.0), view.log.ego_index
    r = FrameRenderer(view)
    px = r.data_to_pixel(k, [[view.log.x[k, e], view.log.y[k, e]]])[0]
    assert 0 <= px[0] < S.width_px and 0 <= px[1] < S.height_px
    assert _colour_near(img, px, S.ego, radius=1)
    # on the map (legend and speed strip aside) the ego's colour is only where the ego is
    r.render(k)
    mask = np.abs(img.astype(float) - _rgb(S.ego)).max(-1) <= 12
    box = r.ax.get_window_extent()  # the legend is outside the map, so nothing on the map but the ego is masked
    mask[: int(S.height_px - box.y1) + 1] = False
    mask[int(S.height_px - box.y0) - 1:] = False
    rows, cols = np.nonzero(mask)
    assert len(rows) > 50 and np.hypot(cols - px[0], rows - px[1]).max() < 40


def test_legend_is_outside_the_map_and_the_strip_and_styles_differ_in_greyscale(adv_run):
    run, _ = adv_run
    r = FrameRenderer(load_run(run))
    r.render(30)
    renderer = r.canvas.get_renderer()
    legend = r.legend.get_window_extent(renderer)
    others = [r.ax.get_window_extent(renderer), r.strip.ax.get_window_extent(renderer),
              r.strip.title.get_window_extent(renderer)]
    for other in others:
        assert not legend.overlaps(other), (legend, other)
    title = r.strip.title.get_window_extent(renderer)
    assert title.x1 <= S.width_px and not title.overlaps(r.ax.get_window_extent(renderer))
    grey = {n: np.dot(to_rgb(getattr(S, n)), [0.299, 0.587, 0.114]) for n in ("ego", "adversary", "background")}
    assert min(abs(grey[a] - grey[b]) for a, b in (("ego", "adversary"), ("ego", "background"),
                                                     ("adversary", "background"))) > 0.1
    assert r._ego_plan.get_linestyle() != r._adv_plan.get_linestyle()
    assert r._ego_plan.get_marker() != r._adv_plan.get_marker()


def test_camera_keeps_the_ego_in_view_every_frame(run_dir):
    view = load_run(run_dir)
    r, log, e = FrameRenderer(view), view.log, view.log.ego_index
    px = np.array([r.data_to_pixel(k, [[log.x[k, e], log.y[k, e]]])[0] for k in range(log.num_steps)])
    ok = np.isfinite(log.x[:, e])
    assert ((px[ok, 0] > 0) & (px[ok, 0] < S.width_px) & (px[ok, 1] > 0) & (px[ok, 1] < S.height_px)).all()
    assert np.ptp(px[ok, 0]) < 0.2 * S.width_px  # followed, not drifting across the screen


def test_gif_frames_at_size_and_changing(run_dir, tmp_path):
    out = tmp_path / "run.gif"
    stats = render_run(run_dir, out, fps=5.0)
    log = load_run(run_dir).log
    steps, seconds = frame_steps(log.num_steps, log.dt, 5.0)
    assert stats.frames == len(steps) and seconds == pytest.approx(0.2)
    with Image.open(out) as gif:
        assert gif.size == (S.width_px, S.height_px) and gif.n_frames == len(steps)
        assert gif.info["duration"] == 200
        gif.seek(0)
        first = np.asarray(gif.convert("RGB"), float)
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB"), float)
    assert np.abs(first - last).max(-1).mean() > 0.01 * 255 or (np.abs(first - last).max(-1) > 30).mean() > 0.005


def test_overlays_are_drawn_when_present(adv_run, tmp_path):
    run, a = adv_run
    view = load_run(run)
    assert set(view.overlays) == {"adv_plan", "neighbor_pred", "guide_path", "guide_speed"}
    assert view.adversary_index == a
    k = 30
    img = FrameRenderer(view).render(k)
    px = FrameRenderer(view).data_to_pixel(k, [[view.log.x[k, a], view.log.y[k, a]]])[0]
    assert _colour_near(img, px, S.adversary, radius=1)
    for colour in (S.adv_plan, S.prediction, S.guide_path):
        assert (np.abs(img.astype(float) - _rgb(colour)).max(-1) <= 12).sum() > 20, colour


def test_frame_steps_and_camera_fill():
    steps, sec = frame_steps(200, 0.1, 10.0)
    assert len(steps) == 200 and sec == pytest.approx(0.1)
    steps, sec = frame_steps(200, 0.1, 2.0)
    assert list(steps[:3]) == [0, 5, 10] and sec == pytest.approx(0.5)
    x = np.array([np.nan, 0.0, 1.0, np.nan, 3.0])
    lim = follow(x, np.zeros(5), np.zeros(5), width_m=100.0, aspect=0.5, lookahead_m=0.0, smooth_steps=1)
    assert np.isfinite(lim).all() and lim[0, 0] == lim[1, 0] and lim[3, 0] == lim[2, 0]
    assert lim[0, 1] - lim[0, 0] == pytest.approx(100.0) and lim[0, 3] - lim[0, 2] == pytest.approx(50.0)


def test_plots_on_synthetic_data(tmp_path):
    results = {"cut-in": {"No-Adv": {"score": [0.9, 1.0], "collision_rate": 0.0},
                          "Adv": {"score": [0.5, 0.7, 0.6], "collision_rate": 0.4}},
               "lead-braking": {"No-Adv": {"score": 0.98}, "Adv": {"score": [0.8, 0.6]}}}
    fig = plots.stress_bars(results, ["score", "collision_rate"], out=tmp_path / "stress.png", title="stress")
    w, h = (fig.get_size_inches() * 120).round().astype(int)
    assert Image.open(tmp_path / "stress.png").size == (w, h)
    plots.guidance_curves([0.0, 0.5, 1.0], {"DPS": np.random.default_rng(0).random((4, 3)), "DAPSE": [0.1, 0.2, 0.4]},
                          "guidance scale", "collision rate", out=tmp_path / "curves.png")
    plots.guidance_tradeoff({"DPS": ([0.1, 0.2], [0.3, 0.5]), "DAPSE": (0.15, 0.6)}, "realism deviation",
                            "collision rate", out=tmp_path / "tradeoff.png")
    for name in ("curves.png", "tradeoff.png"):
        assert Image.open(tmp_path / name).size[0] > 300
    with pytest.raises(ValueError):
        plots.guidance_curves([0, 1], {"bad": [1, 2, 3]}, "x", "y")
    assert plots.mean_std([np.nan, 1.0, 3.0]) == (2.0, 1.0)




def test_bad_input_is_one_line_and_exit_2(run_dir, tmp_path, capsys):
    one_line_error(capsys, ["render", str(tmp_path), "-o", str(tmp_path / "a.png")], "not a run directory")
    one_line_error(capsys, ["render", str(tmp_path / "nope"), "-o", str(tmp_path / "a.png")], "not a run directory")
    one_line_error(capsys, ["render", str(run_dir), "-o", str(tmp_path / "a.mp4")], "unsupported", ".gif")
    one_line_error(capsys, ["render", str(run_dir), "-o", str(tmp_path / "a.png"), "--at", "99"], "outside the run")
    one_line_error(capsys, ["render", str(run_dir), "-o", str(tmp_path / "a.gif"), "--at", "1"], "--at")
    blocker = tmp_path / "file"
    blocker.write_text("")
    one_line_error(capsys, ["render", str(run_dir), "-o", str(blocker / "a.png")], "cannot write")
    one_line_error(capsys, ["render", str(run_dir), "-o", str(tmp_path / "a.gif"), "--fps", "0"], "--fps")
