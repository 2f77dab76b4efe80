"""``view.html`` (issue #20): self-contained, loads in a real headless browser (Debian's chromium,
installed by .ci/run) without console errors, and renders a non-blank 3-D scene."""

import pathlib
import re
import shutil
import subprocess

import numpy as np
import pytest

import cdmp
from cdmp.app import report
from cdmp.app.problem import load_problem
from cdmp.app.viewer import arm_points, view_figure

ROOT = pathlib.Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
#: console lines that are the browser's own performance notes, not page errors
BENIGN = ("GL Driver Message", "willReadFrequently")


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    out = tmp_path_factory.mktemp("view")
    p = load_problem(ROOT / "problems" / "paper_fig7_obstacle.toml", ["task.dt=0.01"])
    rep = report.solve(p, out)
    assert "view.html" in rep["files"]
    return out / "view.html"


def test_the_page_is_self_contained(page):
    html = page.read_text(encoding="utf-8")
    assert not re.search(r"<script[^>]+src=[\"']https?:", html)       # nothing fetched from the network
    assert "Plotly.newPlot" in html and len(html) > 1_000_000          # plotly.js embedded
    for name in ("demonstration", "plan", "goal path", "sphere 1", "frames: body x", "A: start"):
        assert f'"name":"{name}"' in html, name


def test_it_renders_in_headless_chromium_without_console_errors(page, tmp_path):
    assert CHROMIUM, "chromium is needed for this test: apt-get install -y chromium (.ci/run does)"
    shot = tmp_path / "shot.png"
    r = subprocess.run([CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
                        "--use-angle=swiftshader", "--window-size=1200,900", "--virtual-time-budget=8000",
                        "--enable-logging=stderr", "--v=0", f"--screenshot={shot}", page.as_uri()],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    console = [ln for ln in r.stderr.splitlines() if ":CONSOLE" in ln and not any(b in ln for b in BENIGN)]
    errors = [ln for ln in console if "Error" in ln or "Uncaught" in ln or "WebGL" in ln]
    assert not errors, errors
    import matplotlib.image as mpimg
    img = mpimg.imread(shot)[..., :3]
    assert img.shape[0] >= 800 and img.shape[1] >= 1100
    # the plan's line (royalblue) and the sphere (crimson, translucent) are drawn in the 3-D canvas
    blue = np.all(np.abs(img - np.array([65, 105, 225]) / 255) < 0.12, axis=-1)
    reddish = (img[..., 0] > 0.6) & (img[..., 1] < 0.5) & (img[..., 2] < 0.6)
    centre = (slice(150, 750), slice(250, 1000))
    assert blue[centre].sum() > 200, blue[centre].sum()
    assert reddish[centre].sum() > 500, reddish[centre].sum()
    assert len(np.unique((img[centre] * 255).astype(int).reshape(-1, 3), axis=0)) > 100   # not blank


def test_arm_points_end_at_the_forward_kinematics():
    robot = cdmp.Robot.load("panda")
    rng = np.random.default_rng(3)
    q = robot.home + 0.2 * rng.standard_normal((4, robot.n))
    A = arm_points(robot, q)
    assert A.shape == (4, robot.n + 1, 3)
    for k in range(4):
        np.testing.assert_allclose(A[k, -1], robot.forward_kinematics(q[k])[0], atol=1e-12)
    # the arm is animated: one polyline per frame, with the end effector last
    traj = cdmp.fit(cdmp.app.builtin.demonstration("paper_fig7")).rollout(dt=0.02)
    fig = view_figure(traj, arm=A)
    arm_frames = [d for f in fig.frames for d in f.data if d.name == "arm"]
    assert len(arm_frames) == len(fig.frames) and len(arm_frames[0].x) == robot.n + 1
