"""Meshcat playback (issue 6): the published animation, bad input, and real-browser screenshots."""

from __future__ import annotations

import base64
import re
import shutil
import signal
import subprocess
import sys
import tomllib
import urllib.error
import urllib.request
from pathlib import Path

import meshcat.transformations as tf
import numpy as np
import pandas as pd
import pinocchio as pin
import pytest
import tomli_w
import umsgpack

from ddrobot import playback
from ddrobot import scenario as sc
from ddrobot.cli import main
from ddrobot.errors import InputError
from ddrobot.results import write_result
from ddrobot.simulation import simulate

SHORT = {"trajectory.duration_s": 0.5, "trajectory.settle_s": 0.2}
DURATION = 0.7  # s of simulated motion in the SHORT runs
T = np.array([[1.0, 0.0], [-1.0, 1.0]])  # q = T θ for the belt-driven arm (DESIGN §2)
CHROMIUM = shutil.which("chromium")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason="headless Chromium is not installed (Debian package `chromium`; .ci/run installs it)",
)


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Short model-correction and conventional runs of the paper's move."""
    root = tmp_path_factory.mktemp("results")
    out = {}
    for variant in ("model-correction", "conventional"):
        scenario = sc.resolve(None, {**SHORT, "controller.feedback": variant})
        run = simulate(scenario)
        out[variant] = write_result(root / variant, run.metrics, run.timeseries, scenario)
    return out


# --------------------------------------------------------------------------- helpers
def _commands(html: str) -> list[dict]:
    """The Meshcat commands embedded in a static HTML page."""
    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def _animation(html: str) -> dict[str, dict[str, list[dict]]]:
    """Published animation as {node path: {track name: keys}}, plus the clip fps under "fps"."""
    (cmd,) = [c for c in _commands(html) if c["type"] == "set_animation"]
    clips = {a["path"]: a["clip"] for a in cmd["animations"]}
    assert len({c["fps"] for c in clips.values()}) == 1
    return {
        path: {t["name"]: t["keys"] for t in clip["tracks"]} | {"fps": clip["fps"]}
        for path, clip in clips.items()
    }


def _published_pose(track: dict[str, list[dict]], k: int) -> np.ndarray:
    """Homogeneous transform of keyframe k of one node's track."""
    position, quaternion = track[".position"][k], track[".quaternion"][k]
    assert position["time"] == quaternion["time"] == k
    x, y, z, w = quaternion["value"]
    pose = tf.quaternion_matrix([w, x, y, z])
    pose[:3, 3] = position["value"]
    return pose


class _Truth:
    """Independent reference: Pinocchio on the URDF, angles interpolated from the parquet file."""

    def __init__(self, folder: Path) -> None:
        urdf = tomllib.loads((folder / "scenario.toml").read_text())["robot"]["urdf"]
        self.model = pin.buildModelFromUrdf(urdf, mimic=True)
        self.geom = pin.buildGeomFromUrdf(self.model, urdf, pin.GeometryType.VISUAL)
        self.data, self.geom_data = self.model.createData(), self.geom.createData()
        self.frame = pd.read_parquet(folder / "timeseries.parquet")

    def theta(self, signal_name: str, t: float) -> np.ndarray:
        return np.array([np.interp(t, self.frame["t"], self.frame[f"{signal_name}.m{i}"]) for i in (1, 2)])

    def geometry_poses(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        pin.forwardKinematics(self.model, self.data, T @ theta)
        pin.updateGeometryPlacements(self.model, self.data, self.geom, self.geom_data)
        return {g.name: self.geom_data.oMg[i].homogeneous for i, g in enumerate(self.geom.geometryObjects)}

    def joint_poses(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        pin.forwardKinematics(self.model, self.data, T @ theta)
        return {self.model.names[j]: self.data.oMi[j].homogeneous for j in range(1, self.model.njoints)}


# --------------------------------------------------------------------------- the animation
def test_frames_pose_the_logged_angles(results: dict[str, Path], tmp_path: Path) -> None:
    """Frame k shows simulated time k·speed/fps: the link side, deflection magnified K times."""
    speed, fps, k_exaggerate = 0.5, 30, 40.0
    html = playback.write_html(
        [results["model-correction"]], tmp_path / "x.html", speed=speed, fps=fps, exaggerate=k_exaggerate
    )
    anim = _animation(html.read_text())
    root = "/meshcat/ddrobot/model-correction"
    truth = _Truth(results["model-correction"])
    n_frames = int(np.ceil(DURATION * fps / speed)) + 1
    largest_deflection = 0.0
    for name in truth.geometry_poses(np.zeros(2)):
        track = anim[f"{root}/robot/visuals/{name}"]
        assert track["fps"] == fps and len(track[".position"]) == n_frames
    for k in range(n_frames):
        t = k * speed / fps
        rotor, link = truth.theta("theta_rotor", t), truth.theta("theta_link", t)
        shown = rotor + k_exaggerate * (link - rotor)
        for name, pose in truth.geometry_poses(shown).items():
            published = _published_pose(anim[f"{root}/robot/visuals/{name}"], k)
            np.testing.assert_allclose(published, pose, atol=1e-9)
        wafer = truth.geometry_poses(shown)["wafer_0"][:3, 3]
        largest_deflection = max(
            largest_deflection, np.linalg.norm(wafer - truth.geometry_poses(link)["wafer_0"][:3, 3])
        )
        for joint, pose in truth.joint_poses(rotor).items():
            np.testing.assert_allclose(
                _published_pose(anim[f"{root}/rotor_side/{joint}"], k), pose, atol=1e-9
            )
    assert largest_deflection > 5e-3  # m: K = 40 moves the wafer visibly off the true link side


def test_cli_writes_both_variants_at_60_fps(
    results: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Defaults: 60 fps real time; the second result is a ghost in its own colour, with paths and target."""
    out = tmp_path / "sub" / "play.html"
    assert (
        main(["play", str(results["model-correction"]), str(results["conventional"]), "--html", str(out)])
        == 0
    )
    assert str(out) in capsys.readouterr().out and not list(out.parent.glob("*.tmp"))
    html = out.read_text()
    anim = _animation(html)
    n_frames = round(DURATION * 60) + 1
    for variant in ("model-correction", "conventional"):
        track = anim[f"/meshcat/ddrobot/{variant}/robot/visuals/wafer_0"]
        assert track["fps"] == 60 and len(track[".position"]) == n_frames
    objects = {c["path"]: c["object"] for c in _commands(html) if c["type"] == "set_object"}
    ghost = objects["/meshcat/ddrobot/conventional/robot/visuals/forearm_0"]["materials"][0]
    solid = objects["/meshcat/ddrobot/model-correction/robot/visuals/forearm_0"]["materials"][0]
    assert ghost["transparent"] and ghost["opacity"] < 0.5 and ghost["polygonOffset"]
    assert not solid["transparent"] and solid["color"] == 0xE58C26  # the URDF's arm_orange
    assert ghost["color"] != solid["color"]
    assert "/meshcat/ddrobot/conventional/robot/visuals/base_link_0" not in objects  # the base is drawn once
    for node in ("model-correction/reference_path", "model-correction/wafer_path", "conventional/wafer_path"):
        assert f"/meshcat/ddrobot/{node}" in objects
    assert "/meshcat/ddrobot/target" in objects
    target = next(
        c for c in _commands(html) if c["type"] == "set_transform" and c["path"] == "/meshcat/ddrobot/target"
    )
    shift = next(
        c for c in _commands(html) if c["type"] == "set_transform" and c["path"] == "/meshcat/ddrobot"
    )
    np.testing.assert_allclose(np.reshape(target["matrix"], (4, 4)).T[:2, 3], [0.7, 0.0], atol=1e-6)
    assert np.reshape(shift["matrix"], (4, 4)).T[0, 3] < -0.1  # workspace centre moved to the orbit target
    camera = [c for c in _commands(html) if c["path"] == "/Cameras/default/rotated/<object>"]
    assert camera and camera[0]["property"] == "position"


def test_play_api_draws_into_a_given_viewer(results: dict[str, Path]) -> None:
    viewer = playback.open_viewer()
    try:
        assert playback.play(results["conventional"], viewer, fps=10) is viewer
        anim = _animation(viewer.static_html())
        assert len(anim["/meshcat/ddrobot/conventional/robot/visuals/wafer_0"][".position"]) == 8
    finally:
        playback.close_viewer(viewer)


def test_repeated_variants_get_their_own_robot(results: dict[str, Path]) -> None:
    recordings = playback.read_recordings([results["conventional"]] * 3)
    assert [r.label for r in recordings] == ["conventional", "conventional-2", "conventional-3"]


# --------------------------------------------------------------------------- bad input
def _copy(result: Path, dst: Path) -> Path:
    shutil.copytree(result, dst)
    return dst


def _expect_error(capsys: pytest.CaptureFixture[str], *args: str, match: str) -> None:
    """``ddrobot play ARGS`` fails with exit code 2 and one line on stderr matching ``match``."""
    capsys.readouterr()
    assert main(["play", *args]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and re.search(match, lines[0]), lines


def test_not_a_result(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _expect_error(capsys, str(tmp_path), "--html", str(tmp_path / "x.html"), match="not a ddrobot result")
    assert not (tmp_path / "x.html").exists()


def test_missing_time_series(
    results: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gone = _copy(results["model-correction"], tmp_path / "gone")
    (gone / "timeseries.parquet").unlink()
    _expect_error(capsys, str(gone), "--html", str(tmp_path / "x.html"), match="no timeseries.parquet")
    partial = _copy(results["model-correction"], tmp_path / "partial")
    frame = pd.read_parquet(partial / "timeseries.parquet")
    frame.drop(columns=["theta_link.m2"]).to_parquet(partial / "timeseries.parquet")
    with pytest.raises(InputError, match="no time series theta_link.m2"):
        playback.read_recordings([partial])


def test_results_of_different_robots(
    results: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = _copy(results["conventional"], tmp_path / "other")
    scenario = tomllib.loads((other / "scenario.toml").read_text())
    urdf = Path(scenario["robot"]["urdf"]).read_text()
    joint = '<origin xyz="0.25 0 0.03" rpy="0 0 0"/>'  # elbow and wrist: both links 5 cm longer
    assert urdf.count(joint) == 2
    longer = urdf.replace(joint, '<origin xyz="0.30 0 0.03" rpy="0 0 0"/>')
    (tmp_path / "longer.urdf").write_text(longer)
    scenario["robot"]["urdf"] = str(tmp_path / "longer.urdf")
    (other / "scenario.toml").write_text(tomli_w.dumps(scenario))
    args = (str(results["model-correction"]), str(other), "--html", str(tmp_path / "x.html"))
    _expect_error(capsys, *args, match="different robot")


@pytest.mark.parametrize(
    ("flag", "value"), [("--speed", "0"), ("--fps", "0"), ("--exaggerate", "-1"), ("--speed", "nan")]
)
def test_bad_options(
    results: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], flag: str, value: str
) -> None:
    args = (str(results["conventional"]), flag, value, "--html", str(tmp_path / "x.html"))
    _expect_error(capsys, *args, match=flag)


def test_no_server_at_zmq_url(results: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    _expect_error(
        capsys, str(results["conventional"]), "--zmq-url", "tcp://127.0.0.1:9", match="no Meshcat server"
    )


# --------------------------------------------------------------------------- in a real browser
def _screenshot(url: str, budget_ms: int, tmp_path: Path) -> np.ndarray:
    """RGB pixels of headless Chromium's screenshot of ``url`` after ``budget_ms`` of virtual time."""
    from PIL import Image

    png = tmp_path / f"shot-{budget_ms}.png"
    for attempt in range(3):  # headless Chromium now and then hangs at start-up: retry, fresh profile
        profile = tmp_path / f"profile-{budget_ms}-{attempt}"
        try:
            subprocess.run(
                [
                    CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                    "--no-first-run", "--disable-background-networking", "--disable-component-update",
                    "--disable-sync",
                    "--disable-dev-shm-usage", "--enable-unsafe-swiftshader", f"--user-data-dir={profile}",
                    "--window-size=800,600", f"--virtual-time-budget={budget_ms}", f"--screenshot={png}", url,
                ],
                capture_output=True,
                timeout=45,
                check=False,
            )  # fmt: skip
        except subprocess.TimeoutExpired:
            continue
        if png.is_file():
            break
    assert png.is_file(), f"Chromium wrote no screenshot of {url}"
    return np.asarray(Image.open(png).convert("RGB")).astype(int)


def _assert_robot_moves_in_colour(early: np.ndarray, late: np.ndarray) -> None:
    """The two shots differ, and both show the URDF's orange forearm and green end effector."""
    changed = np.any(np.abs(early - late) > 30, axis=2).mean()
    assert changed > 0.005, f"only {changed:.2%} of the pixels changed: the robot did not move"
    for shot in (early, late):
        r, g, b = shot[..., 0], shot[..., 1], shot[..., 2]
        orange = (r > 170) & (g > 80) & (g < 190) & (b < 90)
        green = (g > 110) & (g > r + 50) & (g > b + 40)
        assert orange.mean() > 0.002 and green.mean() > 0.002, "the robot's colours are not on screen"


@needs_chromium
def test_offline_html_in_chromium(results: dict[str, Path], tmp_path: Path) -> None:
    html = playback.write_html([results["model-correction"]], tmp_path / "play.html", speed=0.5)
    url = html.resolve().as_uri()
    _assert_robot_moves_in_colour(_screenshot(url, 200, tmp_path), _screenshot(url, 1500, tmp_path))


@needs_chromium
def test_live_server_in_chromium(results: dict[str, Path], tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "ddrobot.cli", "play", str(results["model-correction"]), "--speed", "0.1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("meshcat"), line + proc.stderr.read()
        url = line.split()[1]
        _assert_robot_moves_in_colour(_screenshot(url, 500, tmp_path), _screenshot(url, 5000, tmp_path))
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0, proc.stderr.read()
        with pytest.raises(urllib.error.URLError):
            urllib.request.urlopen(url, timeout=5)  # the server stopped with the command
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
