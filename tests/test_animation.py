"""The picture of the motion: frames, files, renderers, and the analytic-vs-MuJoCo overlay."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from PIL import Image

from adaptive_contact.animation import (
    FRAME_SIZE,
    RendererUnavailable,
    animate,
    fingertip_radius,
    frame_indices,
    link_points,
    overlay_figure,
)
from adaptive_contact.scenarios import build, load_scenario
from adaptive_contact.simulation import SampledData


@pytest.fixture(scope="module")
def paper_run():
    setup = build(load_scenario("paper", {"simulation.duration": 2.0}))
    return setup, setup.simulate(SampledData(1000.0))


def _mujoco_offscreen() -> str | None:
    """None when MuJoCo can render offscreen here, else the reason. The plant module is imported
    before mujoco itself so that its headless OpenGL default (MUJOCO_GL=egl) applies."""
    mujoco_plant = pytest.importorskip("adaptive_contact.plants.mujoco_plant")
    from adaptive_contact.animation import open_mujoco_renderer

    mujoco = mujoco_plant.mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
    try:
        open_mujoco_renderer(model, 32, 32).close()
    except RendererUnavailable as exc:
        return str(exc)
    return None


def test_frame_times_follow_fps_and_speed():
    t = np.arange(0, 10001) * 1e-3
    assert frame_indices(t, 20, 1.0).size == 201
    assert frame_indices(t, 20, 2.0).size == 101  # time-lapse x2
    idx = frame_indices(t, 10, 1.0)
    np.testing.assert_allclose(t[idx], np.arange(101) * 0.1, atol=1e-9)
    with pytest.raises(ValueError, match="fps and speed must be > 0"):
        frame_indices(t, 0, 1.0)


def test_links_and_radius_from_the_models(paper_run):
    setup, r = paper_run
    q = r.q[500]
    pts = link_points(setup.robot, q)
    np.testing.assert_allclose(pts[1], 0.3 * np.array([np.cos(q[0]), np.sin(q[0])]), atol=1e-15)
    np.testing.assert_allclose(pts[2], setup.robot.fk(q), atol=1e-15)
    assert fingertip_radius(r) == pytest.approx(setup.contact.radius, abs=1e-9)


def test_matplotlib_gif_has_the_expected_frames(paper_run, tmp_path):
    setup, r = paper_run
    path = animate(r, setup.robot, tmp_path / "paper.gif", fps=10, renderer="matplotlib")
    assert path.stat().st_size > 10_000
    with Image.open(path) as im:
        assert im.n_frames == 21  # 2 s at 10 frames per simulated second
        assert im.size == FRAME_SIZE
        first = np.asarray(im.convert("RGB"))
        im.seek(20)
        last = np.asarray(im.convert("RGB"))
    assert np.mean(first != last) > 0.001  # the picture moves


def test_three_d_robot_animates(tmp_path):
    setup = build(load_scenario("cartesian3d", {"simulation.duration": 0.5}))
    r = setup.simulate(SampledData(1000.0))
    path = animate(r, setup.robot, tmp_path / "c3.gif", fps=10, renderer="matplotlib")
    with Image.open(path) as im:
        assert im.n_frames == 6


def test_mujoco_renderer_or_a_clear_message(paper_run, tmp_path):
    """Where an offscreen OpenGL context exists (EGL here), MuJoCo draws the frames; where it does
    not, renderer='mujoco' names what is missing and 'auto' falls back to matplotlib."""
    setup, r = paper_run
    reason = _mujoco_offscreen()
    if reason is None:
        path = animate(r, setup.robot, tmp_path / "mj.gif", fps=5, renderer="mujoco")
        with Image.open(path) as im:
            assert im.n_frames == 11
            im.seek(5)
            scene = np.asarray(im.convert("RGB"))[40:500]
        assert scene.std() > 5  # not a blank image
    else:
        assert "MUJOCO_GL" in reason and "renderer='matplotlib'" in reason
        with pytest.raises(RendererUnavailable):
            animate(r, setup.robot, tmp_path / "mj.gif", fps=5, renderer="mujoco")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            path = animate(r, setup.robot, tmp_path / "auto.gif", fps=5, renderer="auto")
        assert any("Falling back to the matplotlib renderer" in str(w.message) for w in caught)
        with Image.open(path) as im:
            assert im.n_frames == 11


def test_mp4(paper_run, tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v2 as imageio

    setup, r = paper_run
    path = animate(r, setup.robot, tmp_path / "paper.mp4", fps=5, renderer="matplotlib")
    reader = imageio.get_reader(path)
    try:
        frames = sum(1 for _ in reader)
    finally:
        reader.close()
    assert frames == 11


def test_bad_arguments_say_what_is_expected(paper_run, tmp_path):
    setup, r = paper_run
    with pytest.raises(ValueError, match="must end in .gif or .mp4"):
        animate(r, setup.robot, tmp_path / "x.avi")
    with pytest.raises(ValueError, match="renderer must be one of"):
        animate(r, setup.robot, tmp_path / "x.gif", renderer="vtk")


def test_overlay_figure(paper_run, tmp_path):
    mujoco_plant = pytest.importorskip("adaptive_contact.plants.mujoco_plant")
    simulate_on_mujoco = mujoco_plant.simulate_on_mujoco

    setup, ra = paper_run
    rm = simulate_on_mujoco(setup, SampledData(1000.0), 0.5)
    path = tmp_path / "overlay.png"
    overlay_figure(ra, rm, path)
    with Image.open(path) as im:
        assert im.size[0] > 800
    fig = overlay_figure(ra, rm)
    try:
        title = fig.get_suptitle()
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
    assert title.startswith("paper: analytic plant (frictionless) vs MuJoCo plant")
    assert "sampled 1000 Hz" in title


def test_without_opengl_auto_falls_back_and_mujoco_says_why(tmp_path):
    """A fresh interpreter whose MuJoCo must use GLFW with no display (no OpenGL context to be had):
    renderer='mujoco' raises a message naming MUJOCO_GL, EGL and OSMesa; 'auto' warns and still
    writes the GIF with matplotlib."""
    import os
    import subprocess
    import sys

    pytest.importorskip("mujoco")
    mj_gif, auto_gif = tmp_path / "mj.gif", tmp_path / "auto.gif"
    script = f"""
import warnings
from adaptive_contact.animation import RendererUnavailable, animate
from adaptive_contact.scenarios import build, load_scenario
from adaptive_contact.simulation import SampledData
s = build(load_scenario("paper", {{"simulation.duration": 0.2}}))
r = s.simulate(SampledData(1000.0))
try:
    animate(r, s.robot, r"{mj_gif}", fps=10, renderer="mujoco")
    print("RENDERED")
except RendererUnavailable as exc:
    print("MESSAGE", exc)
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    animate(r, s.robot, r"{auto_gif}", fps=10, renderer="auto")
print("WARNED", any("Falling back" in str(w.message) for w in caught))
"""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glfw"
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "MESSAGE" in out.stdout and "MUJOCO_GL=glfw" in out.stdout
    assert "MUJOCO_GL=egl" in out.stdout and "MUJOCO_GL=osmesa" in out.stdout
    assert "WARNED True" in out.stdout
    with Image.open(auto_gif) as im:
        assert im.n_frames == 3
