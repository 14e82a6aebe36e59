"""Meshcat playback (issue 6): the published animation, bad input, and real-browser screenshots."""

from __future__ import annotations

import base64
import contextlib
import fcntl
import io
import json
import os
import queue
import re
import select
import shutil
import signal
import subprocess
import sys
import threading
import time
import tomllib
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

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
T = np.array([[1.0, 0.0], [-1.0, 1.0]])  # q = T θ for the belt-driven arm (docs/model.md)
CHROMIUM = shutil.which("chromium")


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


def test_results_are_read_by_ddrobot_results(results: dict[str, Path]) -> None:
    from ddrobot import results as res

    assert playback.Recording is res.Recording and playback.read_recording is res.read_recording
    rec = res.read_recording(results["model-correction"])
    assert rec.label == "model-correction" and rec.theta_rotor.shape == (len(rec.t), rec.robot.nq)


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
# Headless Chromium is driven over the DevTools protocol on a pipe (--remote-debugging-pipe, no
# Python dependency): load the page, wait until Meshcat has applied every command of the scene,
# pause the animation and seek it to a chosen time, then screenshot. No virtual-time budget: it is
# not animation time (Meshcat's animation advances once per rendered frame, and under virtual time
# the frames come at the machine's real pace). Nothing depends on the machine's speed, and every
# exchange with the browser has a deadline.
IN_CI = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")
BROWSER_DEADLINE_S = 60.0  # a hung browser fails the test this long after it was started
SERVER_START_S = 60.0  # `ddrobot play` prints its URL within this long, or the test fails
WINDOW = (800, 600)  # CSS pixels of the screenshots
EARLY, LATE = 0.05, 0.6  # s of simulated time shown: the move has just begun / has ended (SHORT)

# Runs before the page's scripts: counts the commands Meshcat applies, by wrapping the viewer's
# handle_command as the page's `var viewer = new MeshCat.Viewer(...)` stores it.
_COUNT_COMMANDS = """(() => {
    let viewer;
    window.__ddrobot_applied = 0;
    Object.defineProperty(window, "viewer", {
        configurable: true,
        get: () => viewer,
        set: (v) => {
            viewer = v;
            const handle = v.handle_command.bind(v);
            v.handle_command = (cmd) => {
                const out = handle(cmd);
                window.__ddrobot_applied += 1;
                return out;
            };
        },
    });
})();"""
# Pause the animation, seek it to animation time t (s: what the "time" slider does), render now.
_SEEK = """((t) => {
    const animator = viewer.animator;
    animator.pause();
    animator.seek(t);
    animator.display_progress(t);
    viewer.render();
    return animator.actions.map((action) => action.time);
})(%r)"""


@pytest.fixture
def chromium() -> str:
    """The headless Chromium executable; missing, the test skips, or fails when CI=true."""
    if CHROMIUM is None:
        reason = "headless Chromium is not installed (Debian package `chromium`; .ci/run installs it)"
        if IN_CI:
            pytest.fail(f"{reason}; CI is set, so the browser tests must run")
        pytest.skip(reason)
    return CHROMIUM


class _Chromium:
    """A headless Chromium on the DevTools protocol (fds 3 and 4 of the browser, NUL-framed JSON).

    Every call waits at most until ``deadline_s`` after start-up, then raises TimeoutError; the
    browser (its whole process group) is killed on ``close`` / leaving the ``with`` block.
    """

    def __init__(self, executable: str, profile: Path, deadline_s: float = BROWSER_DEADLINE_S) -> None:
        self.deadline_s, self.deadline = deadline_s, time.monotonic() + deadline_s
        self.log = profile.with_name(profile.name + ".log")
        self._id = 0
        self._buffer = bytearray()
        # Protocol pipes on fds ≥ 10 (close-on-exec), so that dup2 onto 3 and 4 cannot clobber them.
        fds = os.pipe() + os.pipe()
        commands_r, self._commands, self._replies, replies_w = (
            fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10) for fd in fds
        )
        for fd in fds:
            os.close(fd)

        def protocol_fds() -> None:  # in the child, before exec: only dup2 (async-signal-safe)
            os.dup2(commands_r, 3)
            os.dup2(replies_w, 4)

        try:
            with self.log.open("wb") as log:
                self.proc = subprocess.Popen(
                    [
                        executable, "--headless", "--no-sandbox", "--disable-gpu",
                        "--enable-unsafe-swiftshader", "--disable-dev-shm-usage", "--no-first-run",
                        "--disable-background-networking", "--disable-component-update", "--disable-sync",
                        "--disable-breakpad", "--disable-crash-reporter",
                        "--remote-debugging-pipe", f"--user-data-dir={profile}",
                        f"--window-size={WINDOW[0]},{WINDOW[1]}", "about:blank",
                    ],
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=log,
                    close_fds=False,  # keep 3 and 4; Python's own descriptors are close-on-exec anyway
                    preexec_fn=protocol_fds,
                    start_new_session=True,  # its own process group: close() kills all its processes
                )  # fmt: skip
        finally:
            os.close(commands_r)
            os.close(replies_w)

    def __enter__(self) -> _Chromium:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the browser: Browser.close (5 s), then kill what is left of its process group."""
        if self.proc.poll() is None:
            self.deadline = min(self.deadline, time.monotonic() + 5)
            with contextlib.suppress(OSError, RuntimeError, TimeoutError):
                self.call("Browser.close")
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=max(0.1, self.deadline - time.monotonic()))
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)  # the group it leads: hung helpers too
        self.proc.wait(timeout=10)
        for fd in (self._commands, self._replies):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _fail(self, what: str) -> str:
        tail = self.log.read_text(errors="replace")[-2000:] if self.log.exists() else ""
        return f"{what}; Chromium's output ends:\n{tail}"

    def _receive(self, method: str) -> dict:
        while b"\0" not in self._buffer:
            left = self.deadline - time.monotonic()
            if left <= 0 or not select.select([self._replies], [], [], left)[0]:
                raise TimeoutError(self._fail(f"{method}: no answer within {self.deadline_s} s of start"))
            chunk = os.read(self._replies, 1 << 20)
            if not chunk:
                raise RuntimeError(self._fail(f"{method}: Chromium closed the protocol pipe (it exited)"))
            self._buffer += chunk
        end = self._buffer.index(b"\0")
        message = json.loads(self._buffer[:end])
        del self._buffer[: end + 1]
        return message

    def call(self, method: str, session: str | None = None, **params: Any) -> dict:
        """Send one protocol command and return its result (events in between are dropped)."""
        self._id += 1
        message = {"id": self._id, "method": method, "params": params}
        if session is not None:
            message["sessionId"] = session
        if not select.select([], [self._commands], [], max(0.0, self.deadline - time.monotonic()))[1]:
            raise TimeoutError(self._fail(f"{method}: Chromium does not read its commands"))
        os.write(self._commands, json.dumps(message).encode() + b"\0")  # small: fits the pipe at once
        while True:
            reply = self._receive(method)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def open(self, url: str) -> str:
        """Load ``url`` in a new tab of WINDOW's size, counting Meshcat's commands; its session id."""
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        self.call("Page.enable", session)
        self.call(
            "Emulation.setDeviceMetricsOverride",
            session,
            width=WINDOW[0],
            height=WINDOW[1],
            deviceScaleFactor=1,
            mobile=False,
        )
        self.call("Page.addScriptToEvaluateOnNewDocument", session, source=_COUNT_COMMANDS)
        navigation = self.call("Page.navigate", session, url=url)
        assert "errorText" not in navigation, f"Chromium cannot load {url}: {navigation['errorText']}"
        return session

    def evaluate(self, session: str, expression: str) -> Any:
        """The JSON value of a JavaScript expression in the page (promises are awaited)."""
        result = self.call(
            "Runtime.evaluate", session, expression=expression, returnByValue=True, awaitPromise=True
        )
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression[:80]!r} threw in the page: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, session: str, expression: str, what: str) -> None:
        """Poll ``expression`` until it is true; TimeoutError (with ``what``) at the deadline."""
        while not self.evaluate(session, expression):
            if time.monotonic() > self.deadline:
                raise TimeoutError(self._fail(f"{what} not within {self.deadline_s} s of start"))
            time.sleep(0.05)

    def screenshot(self, session: str) -> np.ndarray:
        """RGB pixels of the tab, shape (height, width, 3)."""
        from PIL import Image

        png = base64.b64decode(self.call("Page.captureScreenshot", session, format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _shots(browser: _Chromium, url: str, n_commands: int, speed: float) -> list[np.ndarray]:
    """Screenshots of the Meshcat page at ``url`` showing simulated times EARLY and LATE.

    Waits until the page has applied its scene's ``n_commands`` commands, then poses the robot by
    seeking the paused animation (animation time = simulated time / speed).
    """
    session = browser.open(url)
    browser.wait_for(
        session,
        f"window.__ddrobot_applied >= {n_commands} && viewer.animator.actions.length > 0",
        f"Meshcat's scene ({n_commands} commands) at {url}",
    )
    duration = browser.evaluate(session, "viewer.animator.duration")
    shots = []
    for t in (EARLY / speed, LATE / speed):
        assert 0 < t < duration, (t, duration)
        shown = browser.evaluate(session, _SEEK % t)
        assert shown and np.allclose(shown, t, rtol=0, atol=1e-9), f"seek to {t} s: actions at {shown}"
        shots.append(browser.screenshot(session))
    assert shots[0].shape == (WINDOW[1], WINDOW[0], 3)
    return shots


def _assert_robot_moves_in_colour(early: np.ndarray, late: np.ndarray) -> None:
    """The two shots differ, and both show the URDF's orange forearm and green end effector."""
    changed = np.any(np.abs(early - late) > 30, axis=2).mean()
    assert changed > 0.005, f"only {changed:.2%} of the pixels changed: the robot did not move"
    for shot in (early, late):
        r, g, b = shot[..., 0], shot[..., 1], shot[..., 2]
        orange = (r > 170) & (g > 80) & (g < 190) & (b < 90)
        green = (g > 110) & (g > r + 50) & (g > b + 40)
        assert orange.mean() > 0.002 and green.mean() > 0.002, "the robot's colours are not on screen"


def test_offline_html_in_chromium(results: dict[str, Path], tmp_path: Path, chromium: str) -> None:
    speed = 0.5
    html = playback.write_html([results["model-correction"]], tmp_path / "play.html", speed=speed)
    n_commands = len(_commands(html.read_text()))
    with _Chromium(chromium, tmp_path / "profile") as browser:
        early, late = _shots(browser, html.resolve().as_uri(), n_commands, speed)
    _assert_robot_moves_in_colour(early, late)


def _lines(stream: io.TextIOBase) -> queue.Queue[str | None]:
    """The lines of ``stream`` as they come (None at its end), read by a daemon thread."""
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        for line in stream:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return lines


def test_live_server_in_chromium(results: dict[str, Path], tmp_path: Path, chromium: str) -> None:
    speed = 0.1
    reference = playback.write_html([results["model-correction"]], tmp_path / "same.html", speed=speed)
    n_commands = len(_commands(reference.read_text()))  # the server sends the same scene
    stderr = tmp_path / "play.stderr"
    command = ["play", str(results["model-correction"]), "--speed", str(speed)]
    with stderr.open("w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "ddrobot.cli", *command],
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
        )
    try:
        try:
            line = _lines(proc.stdout).get(timeout=SERVER_START_S)
        except queue.Empty:
            pytest.fail(f"`ddrobot play` printed nothing in {SERVER_START_S} s:\n{stderr.read_text()}")
        assert line is not None and line.startswith("meshcat"), f"{line!r}\n{stderr.read_text()}"
        url = line.split()[1]
        with _Chromium(chromium, tmp_path / "profile") as browser:
            early, late = _shots(browser, url, n_commands, speed)
        _assert_robot_moves_in_colour(early, late)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0, stderr.read_text()
        with pytest.raises(urllib.error.URLError):
            urllib.request.urlopen(url, timeout=5)  # the server stopped with the command
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
