"""`ddrobot play` for any robot: UR5 and Panda (example-robot-data, meshes) and the θ-R-Z handler.

Every check compares the page `ddrobot play --html` writes with an independent reference:
Pinocchio on the URDF itself (locked joints removed with ``pin.buildReducedModel``, not with
ddrobot's URDF rewrite; q = T θ with T written out here), the angles interpolated from the
result's parquet file, the mesh files read from disk. The browser tests drive headless Chromium
as tests/test_playback.py does (its helpers).
"""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pinocchio as pin
import pytest
import tomli_w
from test_playback import (  # the DevTools driver and the page decoders
    _SEEK,
    CHROMIUM,
    IN_CI,
    WINDOW,
    _animation,
    _Chromium,
    _commands,
    _published_pose,
)

from ddrobot import playback
from ddrobot import scenario as sc
from ddrobot.cli import main
from ddrobot.results import read_recording, write_result
from ddrobot.simulation import simulate

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"
FPS = 20  # frames per second of the pages (few frames: the checks run per frame)
PANDA_MOVE = {
    "robot.example": "panda",
    "trajectory.kind": "joint",
    "trajectory.start": [0, -0.5, 0, -2.0, 0, 1.6, 0.8],
    "trajectory.end": [0.3, -0.3, 0.1, -1.8, 0.1, 1.7, 0.9],
}
SHORT = {"trajectory.duration_s": 0.3, "trajectory.settle_s": 0.05}
# The robots played: the scenario (a file of experiments/ or None = the defaults), overrides,
# the truth's drive map T (q = T θ: joints for the arms of example-robot-data; the θ-R-Z handler's
# lift is its own coordinate, in m, and its arm's motors set absolute angles) and locked joints.
ROBOTS: dict[str, tuple[str | None, dict[str, Any], np.ndarray, tuple[str, ...]]] = {
    "ur5": (
        "ur5_joint_move.toml",
        {"trajectory.duration_s": 0.5, "trajectory.settle_s": 0.05},
        np.eye(6),
        (),
    ),
    "z_lift": ("z_lift_move.toml", SHORT, np.array([[1.0, 0, 0], [0, 1, 0], [0, -1, 1]]), ()),
    "panda": (None, {**PANDA_MOVE, **SHORT}, np.eye(7), ("panda_finger_joint1", "panda_finger_joint2")),
}
MESH_ROBOTS = ("ur5", "panda")


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Short runs of the three robots, simulated in this process (as test_playback's are)."""
    root = tmp_path_factory.mktemp("robots")
    out = {}
    for name, (file, overrides, _, _) in ROBOTS.items():
        scenario = sc.load(EXPERIMENTS / file, overrides) if file else sc.resolve(None, overrides)
        run = simulate(scenario)
        out[name] = write_result(root / name, run.metrics, run.timeseries, scenario)
    return out


@pytest.fixture(scope="module")
def pages(results: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """``ddrobot play RESULT --html PAGE --fps FPS`` of each robot."""
    root = tmp_path_factory.mktemp("pages")
    out = {}
    for name, folder in results.items():
        out[name] = root / f"{name}.html"
        assert main(["play", str(folder), "--html", str(out[name]), "--fps", str(FPS)]) == 0
    return out


class _Truth:
    """Pinocchio on the result's URDF file, locked joints removed by ``pin.buildReducedModel``."""

    def __init__(self, folder: Path, name: str) -> None:
        robot = tomllib.loads((folder / "scenario.toml").read_text())["robot"]
        urdf = Path(robot["urdf"])
        _, _, self.T, locked = ROBOTS[name]
        shares = [p.parent for p in urdf.parents if p.name == "example-robot-data"]
        dirs = [str(d) for d in shares]  # package://example-robot-data/... resolves in the share folder
        model = pin.buildModelFromUrdf(str(urdf), mimic=not locked)
        geom = pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.VISUAL, package_dirs=dirs)
        if locked:
            ids = [model.getJointId(j) for j in locked]
            model, geom = pin.buildReducedModel(model, geom, ids, pin.neutral(model))
        self.model, self.geom = model, geom
        self.tool = model.getFrameId(robot["tool_frame"] or "wafer")
        self.data, self.geom_data = model.createData(), geom.createData()
        self.frame = pd.read_parquet(folder / "timeseries.parquet")
        self.n = self.T.shape[0]

    def theta(self, signal: str, t: float) -> np.ndarray:
        frame = self.frame
        return np.array([np.interp(t, frame["t"], frame[f"{signal}.m{i + 1}"]) for i in range(self.n)])

    def geometry_poses(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        pin.forwardKinematics(self.model, self.data, self.T @ theta)
        pin.updateGeometryPlacements(self.model, self.data, self.geom, self.geom_data)
        return {g.name: self.geom_data.oMg[i].homogeneous for i, g in enumerate(self.geom.geometryObjects)}

    def joint_poses(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        pin.forwardKinematics(self.model, self.data, self.T @ theta)
        return {self.model.names[j]: self.data.oMi[j].homogeneous for j in range(1, self.model.njoints)}

    def swept(self, times: np.ndarray) -> np.ndarray:
        """Joint origins, visual origins and the tool frame at ``times`` (link side), m."""
        points = []
        for t in times:
            theta = self.theta("theta_link", t)
            points += [pose[:3, 3] for pose in self.geometry_poses(theta).values()]
            points += [pose[:3, 3] for pose in self.joint_poses(theta).values()]
            pin.updateFramePlacements(self.model, self.data)
            points.append(self.data.oMf[self.tool].translation.copy())
        return np.array(points)


def _label(folder: Path) -> str:
    """The robot's node in the page: the result's feedback variant."""
    return json.loads((folder / "metrics.json").read_text())["feedback"]


def _objects(html: str) -> dict[str, dict]:
    return {c["path"]: c["object"] for c in _commands(html) if c["type"] == "set_object"}


def _transform(html: str, path: str) -> np.ndarray:
    (cmd,) = [c for c in _commands(html) if c["type"] == "set_transform" and c["path"] == path]
    return np.reshape(cmd["matrix"], (4, 4)).T


def _line_points(obj: dict) -> np.ndarray:
    (geometry,) = obj["geometries"]
    array = geometry["data"]["attributes"]["position"]["array"]  # a msgpack extension: float32 data
    return np.frombuffer(getattr(array, "data", array), dtype=np.float32).reshape(-1, 3)


# --------------------------------------------------------------------------- the page
@pytest.mark.parametrize("name", list(ROBOTS))
def test_links_and_skeleton_follow_forward_kinematics(name: str, results: dict, pages: dict) -> None:
    """Frame k shows t = k/FPS: every visual at Pinocchio's pose of θ_link (the prismatic lift in
    m), and the rotor-side skeleton's segments join the joint origins and the tool at θ_rotor."""
    truth = _Truth(results[name], name)
    html = pages[name].read_text()
    anim, objects = _animation(html), _objects(html)
    root = f"/meshcat/ddrobot/{_label(results[name])}"
    names = list(truth.geometry_poses(np.zeros(truth.n)))
    skeleton = {
        path: _line_points(obj).astype(float)
        for path, obj in objects.items()
        if path.startswith(f"{root}/rotor_side/")
    }
    n_frames = len(anim[f"{root}/robot/visuals/{names[-1]}"][".position"])
    assert n_frames == int(np.ceil(truth.frame["t"].iloc[-1] * FPS - 1e-9)) + 1
    heights, lifts = [], []
    for k in range(n_frames):
        t = k / FPS
        link, rotor = truth.theta("theta_link", t), truth.theta("theta_rotor", t)
        poses = truth.geometry_poses(link)
        for geometry, pose in poses.items():
            published = _published_pose(anim[f"{root}/robot/visuals/{geometry}"], k)
            np.testing.assert_allclose(published, pose, atol=1e-6, err_msg=f"{geometry} at frame {k}")
        heights.append(poses[names[-1]][2, 3])
        lifts.append(link[0])
        origins = [pose[:3, 3] for pose in truth.joint_poses(rotor).values()]
        pin.updateFramePlacements(truth.model, truth.data)
        origins.append(truth.data.oMf[truth.tool].translation)
        ends = []
        for path, points in skeleton.items():
            pose = _published_pose(anim[path], k)
            ends += list(points @ pose[:3, :3].T + pose[:3, 3])
        gaps = np.linalg.norm(np.array(ends)[:, None] - np.array(origins)[None], axis=2)
        assert gaps.min(axis=1).max() < 1e-6, f"frame {k}: a skeleton end is no joint origin"
        assert gaps.min(axis=0).max() < 1e-6, f"frame {k}: a joint origin is on no skeleton segment"
    if name == "z_lift":  # the whole arm rides on the lift (m)
        assert np.ptp(lifts) > 0.005 and np.ptp(heights) == pytest.approx(np.ptp(lifts), abs=1e-6)


@pytest.mark.parametrize("name", MESH_ROBOTS)
def test_meshes_are_in_the_page(name: str, results: dict, pages: dict) -> None:
    """Every visual of the URDF is sent with its mesh file's contents (example-robot-data's .dae)."""
    truth = _Truth(results[name], name)
    objects = _objects(pages[name].read_text())
    root = f"/meshcat/ddrobot/{_label(results[name])}/robot/visuals"
    for geometry in truth.geom.geometryObjects:
        mesh = Path(geometry.meshPath)
        assert mesh.suffix in (".dae", ".stl") and mesh.is_file(), mesh
        obj = objects[f"{root}/{geometry.name}"]["object"]
        assert obj["type"] == "_meshfile_object" and obj["format"] == mesh.suffix[1:]
        expected = mesh.read_text() if mesh.suffix == ".dae" else mesh.read_bytes()
        assert obj["data"] == expected, f"{geometry.name}: not the contents of {mesh}"


@pytest.mark.parametrize("name", list(ROBOTS))
def test_paths_and_target_in_3d(name: str, results: dict, pages: dict) -> None:
    """The tool's reference and actual paths are its recorded 3-D positions; the target sits at the
    reference's end (the radial arm: the wafer's paths just above it, the station under it)."""
    html = pages[name].read_text()
    objects = _objects(html)
    frame = pd.read_parquet(results[name] / "timeseries.parquet")
    node = f"/meshcat/ddrobot/{_label(results[name])}"
    radial = "wafer_x" in frame.columns
    lift = np.array([0, 0, playback.LINE_LIFT if radial else 0.0])
    actual = "wafer_path" if radial else "tool_path"
    for path, prefix in (("reference_path", "tool_ref"), (actual, "tool")):
        expected = frame[[f"{prefix}_x", f"{prefix}_y", f"{prefix}_z"]].to_numpy() + lift
        np.testing.assert_allclose(_line_points(objects[f"{node}/{path}"]), expected, atol=1e-6)
    end = frame[["tool_ref_x", "tool_ref_y", "tool_ref_z"]].to_numpy()[-1]
    target = _transform(html, "/meshcat/ddrobot/target")[:3, 3]
    np.testing.assert_allclose(target, end - [0, 0, 0.004] if radial else end, atol=1e-6)
    kind = objects["/meshcat/ddrobot/target"]["geometries"][0]["type"]
    assert kind == ("CylinderGeometry" if radial else "SphereGeometry")
    if radial:
        assert np.ptp(frame["tool_z"]) > 0.005  # the lift: the paths really are 3-D


@pytest.mark.parametrize("name", list(ROBOTS))
def test_camera_frames_the_swept_volume(name: str, results: dict, pages: dict) -> None:
    """Every joint, visual origin and tool position of the whole move is in Meshcat's 75° view
    (the orbit controls look at the origin, the drawing is shifted), and the robot fills it."""
    html = pages[name].read_text()
    truth = _Truth(results[name], name)
    points = truth.swept(np.linspace(0, truth.frame["t"].iloc[-1], 12))
    points = points + _transform(html, "/meshcat/ddrobot")[:3, 3]  # the shift to the orbit target
    camera = [c for c in _commands(html) if c["path"] == "/Cameras/default/rotated/<object>"]
    x, y_up, minus_y = camera[-1]["value"]  # three.js is y-up
    eye = np.array([x, -minus_y, y_up])
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, [0, 0, 1])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    depth = (points - eye) @ forward
    vertical = np.abs((points - eye) @ up) / depth
    horizontal = np.abs((points - eye) @ right) / depth
    tan_half = np.tan(np.radians(75 / 2))
    assert np.all(depth > 0.01)
    assert vertical.max() < tan_half and horizontal.max() < tan_half * WINDOW[0] / WINDOW[1]
    assert max(vertical.max() / tan_half, horizontal.max() / (tan_half * WINDOW[0] / WINDOW[1])) > 0.3


# --------------------------------------------------------------------------- reading results
def _without(result: Path, dst: Path, columns: list[str]) -> Path:
    shutil.copytree(result, dst)
    frame = pd.read_parquet(dst / "timeseries.parquet")
    frame.drop(columns=columns).to_parquet(dst / "timeseries.parquet")
    return dst


@pytest.mark.parametrize("name", ["ur5", "z_lift"])
def test_results_without_tool_columns(name: str, results: dict, tmp_path: Path) -> None:
    """Results of older versions (no tool_* columns) get the tool path by forward kinematics."""
    tool = ["tool_x", "tool_y", "tool_z", "tool_ref_x", "tool_ref_y", "tool_ref_z", "tool_error"]
    old = _without(results[name], tmp_path / name, tool)
    rec, new = read_recording(old), read_recording(results[name])
    assert rec.robot.nq == ROBOTS[name][2].shape[0] == rec.theta_link.shape[1]
    np.testing.assert_allclose(rec.tool, new.tool, atol=1e-9)
    np.testing.assert_allclose(rec.tool_ref, new.tool_ref, atol=1e-6)
    assert (rec.wafer is None) == (name == "ur5")
    assert main(["play", str(old), "--html", str(tmp_path / "old.html"), "--fps", "5"]) == 0


def test_example_robot_found_by_name(results: dict, tmp_path: Path) -> None:
    """A result from another installation (its example URDF's path gone) finds the robot by name."""
    moved = tmp_path / "moved"
    shutil.copytree(results["ur5"], moved)
    scenario = tomllib.loads((moved / "scenario.toml").read_text())
    scenario["robot"]["urdf"] = "/nowhere/ur5_robot.urdf"
    (moved / "scenario.toml").write_text(tomli_w.dumps(scenario))
    rec = read_recording(moved)
    assert rec.robot.nq == 6 and rec.robot.spec.tool_frame == "tool0"


def test_missing_mesh_is_one_error_line(
    results: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "result"
    shutil.copytree(results["z_lift"], folder)
    scenario = tomllib.loads((folder / "scenario.toml").read_text())
    urdf = Path(scenario["robot"]["urdf"]).read_text()
    cylinder = '<geometry><cylinder radius="0.08" length="0.1"/></geometry>'  # the carriage
    assert urdf.count(cylinder) == 1
    broken = tmp_path / "broken.urdf"
    broken.write_text(
        urdf.replace(cylinder, '<geometry><mesh filename="package://nowhere/lift.stl"/></geometry>')
    )
    scenario["robot"]["urdf"] = str(broken)
    (folder / "scenario.toml").write_text(tomli_w.dumps(scenario))
    capsys.readouterr()
    assert main(["play", str(folder), "--html", str(tmp_path / "x.html")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "package://nowhere/lift.stl could not be found" in lines[0], lines
    assert not (tmp_path / "x.html").exists()


# --------------------------------------------------------------------------- in a real browser
@pytest.fixture
def chromium() -> str:
    """Headless Chromium, as in tests/test_playback.py: missing, the test skips (fails when CI=true)."""
    if CHROMIUM is None:
        reason = "headless Chromium is not installed (Debian package `chromium`; .ci/run installs it)"
        if IN_CI:
            pytest.fail(f"{reason}; CI is set, so the browser tests must run")
        pytest.skip(reason)
    return CHROMIUM


# Meshes (with vertices) under the first robot, and under the ghost-free scene as a whole.
_MESHES = """(() => {
    const robot = viewer.scene_tree.find(%r.split("/").filter((p) => p)).object;
    let meshes = 0, vertices = 0;
    robot.traverse((o) => {
        if (o.isMesh && o.visible) { meshes += 1; vertices += o.geometry.attributes.position.count; }
    });
    return [meshes, vertices];
})()"""
_HIDE = """(() => {
    viewer.handle_command({
        type: "set_property", path: "/meshcat/ddrobot", property: "visible", value: false,
    });
    viewer.render();
    return true;
})()"""


@pytest.mark.parametrize("name", list(ROBOTS))
def test_robot_renders_in_chromium(
    name: str, results: dict, pages: dict, tmp_path: Path, chromium: str
) -> None:
    """The page builds every visual as a mesh with vertices, the robot covers the view, it moves."""
    html = pages[name]
    truth = _Truth(results[name], name)
    n_commands = len(_commands(html.read_text()))
    with _Chromium(chromium, tmp_path / "profile") as browser:
        session = browser.open(html.resolve().as_uri())
        browser.wait_for(
            session,
            f"window.__ddrobot_applied >= {n_commands} && viewer.animator.actions.length > 0",
            f"Meshcat's scene ({n_commands} commands)",
        )
        meshes, vertices = browser.evaluate(
            session, _MESHES % f"/meshcat/ddrobot/{_label(results[name])}/robot/visuals"
        )
        duration = browser.evaluate(session, "viewer.animator.duration")
        shots = []
        for t in (0.0, duration * 0.999):
            browser.evaluate(session, _SEEK % t)
            shots.append(browser.screenshot(session))
        browser.evaluate(session, _HIDE)
        empty = browser.screenshot(session)
    assert meshes == len(truth.geom.geometryObjects)
    assert vertices > (20_000 if name in MESH_ROBOTS else 500), vertices  # the .dae files' triangles
    for shot in shots:
        covered = np.any(np.abs(shot - empty) > 30, axis=2).mean()
        assert covered > 0.03, f"the robot covers only {covered:.2%} of the view"
    moved = np.any(np.abs(shots[0] - shots[1]) > 30, axis=2).mean()
    assert moved > 0.002, f"only {moved:.2%} of the pixels changed: the robot did not move"
