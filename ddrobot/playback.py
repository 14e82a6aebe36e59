"""Meshcat playback of result folders: live in the browser, or one self-contained HTML file.

Each result is drawn as its own robot (the first with the URDF's materials, the others ghosted in
distinct colours), posed on its link side, the side of the flexible drive the encoders never see:
q = T θ_display with θ_display = θ_rotor + K (θ_link − θ_rotor), K = ``exaggerate`` (1: the true
deflection). A thin skeleton of each robot follows the rotor angles (where a rigid arm would be),
so the deflection shows as the gap between the two. Any fixed-base robot ddrobot simulates plays:
its URDF's meshes (``package://`` URIs resolved against example-robot-data's share folder, the
robot's own package folders and the URDF's folder), prismatic axes posed in metres (q = T θ).
The tool's reference and actual paths are drawn as 3-D lines, and the target (the end of the
reference) as a translucent sphere; on the radial wafer arm the wafer's paths just above the
wafer and the target station as a translucent disk at the wafer's height.

The motion is published as a Meshcat animation (play, pause and scrub in the browser's
"Animations" controls), resampled to ``fps`` frames per second of wall time, each frame showing
``speed / fps`` seconds more of simulated time.

Meshcat 0.3.2 traps (docs/plant.md): Pinocchio's camera helpers fail, and the browser's orbit
controls always look at the world origin (a translation of ``/Cameras/default`` moves the camera,
not what it looks at). The drawing, the grid and the axes are therefore translated so that the
workspace centre sits at the origin, and the camera is placed by its ``position`` property. The
workspace is the robot's whole swept volume (its visuals' bounding boxes at every frame); on the
radial wafer arm, the plane its joints and wafer sweep (centred at the base's height).

Meshcat and Pinocchio's visualizer are imported inside the functions, so importing this module
(the CLI does) stays cheap.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ddrobot.errors import InputError
from ddrobot.results import Recording, read_recording

if TYPE_CHECKING:
    import meshcat
    import pinocchio as pin

    from ddrobot.model import RobotModel

__all__ = [
    "close_viewer",
    "frame_times",
    "open_viewer",
    "play",
    "publish",
    "read_recordings",
    "write_html",
]

ROOT = "ddrobot"  # viewer node (under the given viewer) that holds everything playback draws
GHOST_COLOURS = ((0.85, 0.15, 0.15), (0.60, 0.25, 0.80), (0.05, 0.65, 0.65), (0.95, 0.70, 0.05))  # RGB
GHOST_OPACITY = 0.35
FIRST_LINE_COLOUR = (0.10, 0.10, 0.10)  # RGB of the first result's skeleton and tool path
REFERENCE_COLOUR = (1.0, 1.0, 1.0)  # RGB of the tool's reference path
TARGET_COLOUR, TARGET_OPACITY = (1.0, 0.85, 0.0), 0.5
TARGET_RADIUS = 0.11  # m: a station a little larger than a 200 mm wafer (the radial arm)
TARGET_SPHERE = 0.025  # m: radius of the target sphere of any other robot
CAMERA_MARGIN = 1.05  # × the swept volume's half diagonal: a little room around the robot
CAMERA_DISTANCE = 1.45  # × workspace radius: frames the workspace in Meshcat's 75° (vertical) view
CAMERA_DIRECTION = (0.35, -0.80, 0.85)  # from the workspace centre towards the camera (base frame)
LINE_LIFT = 0.003  # m: overlays drawn this far above the wafer plane
SERVER_TIMEOUT_MS = 3000
# Pinocchio's Meshcat visualizer warns with these, and skips the visual, where it cannot draw one
VISUAL_FAILURES = ("geometry object", "mesh file format", "coal bindings")


def _kinematics(robot: RobotModel) -> tuple[Any, ...]:
    """What must agree for robots to be drawn side by side: joints, their placements, the tool."""
    model = robot.pin_model
    placements = np.array([p.homogeneous for p in model.jointPlacements])
    return tuple(model.names), robot.spec.tool_frame, placements


def read_recordings(result_dirs: Sequence[str | os.PathLike[str]]) -> list[Recording]:
    """Read result folders for playback; they must all be results of one robot.

    Labels are made unique by appending the result's position (``conventional-2``).

    Raises
    ------
    InputError
        No folder, a folder that is not a result (see :func:`read_recording`), or results of
        robots with different joints, joint placements or tool frame.
    """
    if not result_dirs:
        raise InputError("play: give at least one result folder")
    recordings: list[Recording] = []
    for i, folder in enumerate(result_dirs):
        rec = read_recording(folder)
        if any(r.label == rec.label for r in recordings):
            rec = replace(rec, label=f"{rec.label}-{i + 1}")
        recordings.append(rec)
    names, tool, placements = _kinematics(recordings[0].robot)
    for rec in recordings[1:]:
        other_names, other_tool, other_placements = _kinematics(rec.robot)
        if (
            other_names != names
            or other_tool != tool
            or not np.allclose(other_placements, placements, rtol=0, atol=1e-9)
        ):
            raise InputError(
                f"play: {str(rec.folder)!r} ({rec.robot.spec.urdf_path}) is a different robot from "
                f"{str(recordings[0].folder)!r} ({recordings[0].robot.spec.urdf_path}); "
                "results played together must share joints and link lengths"
            )
    return recordings


# --------------------------------------------------------------------------- options
def _check_options(speed: float, fps: int, exaggerate: float) -> None:
    if not (math.isfinite(speed) and speed > 0):
        raise InputError(f"--speed: {speed!r} is not allowed; it must be > 0 (1 = real time)")
    if isinstance(fps, bool) or int(fps) != fps or not 1 <= fps <= 1000:
        raise InputError(f"--fps: {fps!r} is not allowed; use a whole number of frames per second, 1–1000")
    if not (math.isfinite(exaggerate) and exaggerate >= 0):
        raise InputError(f"--exaggerate: {exaggerate!r} is not allowed; it must be ≥ 0 (1 = true deflection)")


def frame_times(recordings: Sequence[Recording], speed: float, fps: int) -> np.ndarray:
    """Simulated time (s) shown by each animation frame: t0 + k·speed/fps up to the longest record."""
    t0 = min(r.t[0] for r in recordings)
    duration = max(r.t[-1] for r in recordings) - t0
    n = math.ceil(duration * fps / speed - 1e-9) + 1
    return t0 + np.arange(n) * (speed / fps)


# --------------------------------------------------------------------------- drawing
def _rgb(colour: Sequence[float]) -> int:
    """RGB in [0, 1] as the integer three.js takes."""
    r, g, b = (int(round(255 * c)) for c in colour)
    return (r << 16) | (g << 8) | b


def _line(points: np.ndarray, colour: Sequence[float], *, segments: bool = False) -> Any:
    """A polyline (or separate segments) through 3-D points (m), drawn over everything."""
    import meshcat.geometry as mg

    kind = mg.LineSegments if segments else mg.Line
    material = mg.LineBasicMaterial(color=_rgb(colour), depthTest=False)
    return kind(mg.PointsGeometry(np.asarray(points, dtype=np.float32).T), material)


class _GhostWindow:
    """A viewer window that sends Pinocchio's Collada meshes of a ghost in the ghost's colour.

    Pinocchio sends a ``.dae`` visual as a Meshcat mesh *object*, whose material is the file's
    own (Meshcat ignores any other); a ghost's is sent as a mesh *geometry* with its material.
    """

    def __init__(self, window: Any, colour: Sequence[float]) -> None:
        self.window, self.colour = window, colour

    def send(self, command: Any) -> Any:
        import meshcat.geometry as mg
        from meshcat.commands import SetObject

        if hasattr(command, "dae_raw") and getattr(command, "path", None) is not None:
            r, g, b, opacity = self.colour
            material = mg.MeshPhongMaterial(color=_rgb((r, g, b)), transparent=True, opacity=opacity)
            _pull_forward(material)
            command = SetObject(mg.MeshGeometry(command.dae_raw, "dae"), material, command.path)
        return self.window.send(command)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.window, name)


def _pull_forward(material: Any) -> None:
    material.properties.update(polygonOffset=True, polygonOffsetFactor=-1.0, polygonOffsetUnits=-4.0)


class _PulledForward:
    """A viewer adaptor that pulls every material set through it towards the camera.

    A ghost nearly coincides with the solid robot; without a (three.js) polygon offset the two
    flicker where they overlap (z-fighting). Pinocchio builds the materials itself, so the offset
    is added on their way to the viewer (Collada meshes: :class:`_GhostWindow`). Everything else
    goes to the wrapped viewer.
    """

    def __init__(self, viewer: meshcat.Visualizer, colour: Sequence[float]) -> None:
        self.viewer, self.colour = viewer, colour

    def __getitem__(self, path: str) -> _PulledForward:
        return _PulledForward(self.viewer[path], self.colour)

    def set_object(self, geometry: Any, material: Any = None) -> Any:
        if material is not None:
            _pull_forward(material)
        return self.viewer.set_object(geometry, material)

    @property
    def window(self) -> _GhostWindow:
        return _GhostWindow(self.viewer.window, self.colour)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.viewer, name)


def _package_dirs(robot: RobotModel) -> list[str]:
    """Where the URDF's mesh URIs are looked for: the robot's own package folders, the URDF's
    folder, and example-robot-data's share folder (``package://example-robot-data/...``)."""
    from ddrobot.examples import package_dir

    dirs = [*robot.spec.package_dirs, str(Path(robot.spec.urdf_path).resolve().parent)]
    with contextlib.suppress(InputError):  # example-robot-data missing: only its robots need it
        dirs.append(str(package_dir()))
    return list(dict.fromkeys(dirs))


def _visuals(robot: RobotModel) -> pin.GeometryModel:
    """The visual model of ``robot`` (from the URDF as its Pinocchio model was built: locked
    joints fixed); InputError, in one line, for a mesh that cannot be found or read."""
    import pinocchio as pin

    from ddrobot.model import prepare_urdf

    xml = prepare_urdf(robot.spec.urdf_xml, robot.spec.locked_joints)
    dirs = _package_dirs(robot)
    try:
        return pin.buildGeomFromUrdfString(robot.pin_model, xml, pin.GeometryType.VISUAL, package_dirs=dirs)
    except (RuntimeError, ValueError) as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise InputError(f"play: {robot.spec.urdf_path}: {reason} (looked in {', '.join(dirs)})") from None


class _Robot:
    """One recording's robot in the viewer: Pinocchio's Meshcat visualizer and a rotor skeleton."""

    def __init__(self, viewer: meshcat.Visualizer, rec: Recording, index: int) -> None:
        from pinocchio.visualize import MeshcatVisualizer

        robot = rec.robot
        self.rec = rec
        self.node = f"{ROOT}/{rec.label}"
        model = robot.pin_model
        self.visuals = visuals = _visuals(robot)
        ghost = None if index == 0 else (*GHOST_COLOURS[(index - 1) % len(GHOST_COLOURS)], GHOST_OPACITY)
        if ghost is not None:  # the fixed base is the same in every result: draw it once
            for geometry in list(visuals.geometryObjects):
                if geometry.parentJoint == 0:
                    visuals.removeGeometryObject(geometry.name)
        self.viz = MeshcatVisualizer(model, None, visuals)
        self.viz.initViewer(viewer=viewer if ghost is None else _PulledForward(viewer, ghost))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            self.viz.loadViewerModel(rootNodeName=f"{self.node}/robot", visual_color=ghost)
        for warning in caught:  # Pinocchio warns (and draws nothing) where it cannot load a visual
            text = " ".join(str(warning.message).split())
            if issubclass(warning.category, UserWarning) and any(m in text for m in VISUAL_FAILURES):
                raise InputError(f"play: {robot.spec.urdf_path}: {text}")
            warnings.warn_explicit(warning.message, warning.category, warning.filename, warning.lineno)
        self.viz.viewer = viewer
        self.colour = FIRST_LINE_COLOUR if ghost is None else ghost[:3]
        self.rotor_data = model.createData()
        self.segments = _skeleton(model, model.getFrameId(robot.spec.tool_frame))
        for joint, points in self.segments.items():
            viewer[f"{self.node}/rotor_side/{model.names[joint]}"].set_object(
                _line(points, self.colour, segments=True)
            )

    def pose(self, viewer: Any, theta_display: np.ndarray, theta_rotor: np.ndarray) -> None:
        """Place the robot at θ_display and the skeleton at θ_rotor (motor coordinates: rad, m on
        a prismatic motor) through ``viewer``.

        ``viewer`` is a meshcat.Visualizer or an animation frame (same ``[]`` and set_transform).
        """
        import pinocchio as pin

        robot, own = self.rec.robot, self.viz.viewer
        self.viz.viewer = viewer
        try:
            self.viz.display(robot.T @ theta_display)
        finally:
            self.viz.viewer = own
        pin.forwardKinematics(robot.pin_model, self.rotor_data, robot.T @ theta_rotor)
        for joint in self.segments:
            viewer[f"{self.node}/rotor_side/{robot.pin_model.names[joint]}"].set_transform(
                self.rotor_data.oMi[joint].homogeneous
            )


def _skeleton(model: pin.Model, tool_frame: int) -> dict[int, np.ndarray]:
    """Per moving joint, line segments (pairs of points, m, in the joint's frame) to its children.

    The children are the child joints and the tool frame, in any kinematic tree; a joint
    without any at a distance from it (the foot of a prismatic lift under the next joint, the
    coinciding axes of a wrist) gets no entry.
    """
    children: dict[int, list[np.ndarray]] = {}
    for joint in range(1, model.njoints):
        children.setdefault(model.parents[joint], []).append(model.jointPlacements[joint].translation)
    tool = model.frames[tool_frame]
    children.setdefault(tool.parentJoint, []).append(tool.placement.translation)
    segments = {}
    for joint, ends in children.items():
        ends = [end for end in ends if np.linalg.norm(end) > 1e-9]
        if joint > 0 and ends:
            segments[joint] = np.array([p for end in ends for p in (np.zeros(3), end)])
    return segments


def _points(robot: RobotModel, thetas: np.ndarray, visuals: pin.GeometryModel | None = None) -> np.ndarray:
    """The workspace the camera frames (m, base frame) at motor positions ``thetas``.

    Shape (m, k, 3): per configuration the joint origins, (with ``visuals``) the corners of
    every visual's bounding box, and, last, the tool frame.
    """
    import pinocchio as pin

    model = robot.pin_model
    data = model.createData()
    tool = model.getFrameId(robot.spec.tool_frame)
    corners = []
    if visuals is not None:
        geometry_data = visuals.createData()
        signs = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)
        for geometry in visuals.geometryObjects:
            shape = geometry.geometry
            shape.computeLocalAABB()
            low, high = np.array(shape.aabb_local.min_), np.array(shape.aabb_local.max_)
            corners.append(low + signs * (high - low))
    points = []
    for theta in thetas:
        pin.framesForwardKinematics(model, data, robot.T @ theta)
        row = [m.translation for m in data.oMi]
        if visuals is not None:
            pin.updateGeometryPlacements(model, data, visuals, geometry_data)
            for placement, box in zip(geometry_data.oMg, corners, strict=True):
                row.extend(box @ placement.rotation.T + placement.translation)
        points.append([*row, data.oMf[tool].translation])
    return np.array(points)


def _draw_paths(viewer: meshcat.Visualizer, robots: Sequence[_Robot], radial: bool) -> None:
    """Reference and actual tool paths of every recording, and the target.

    ``radial``: the wafer arm's drawing, the wafer's paths (nodes ``reference_path`` and
    ``wafer_path``) just above the wafer and the target station, a disk under the reference's
    end; else the tool's (``reference_path`` and ``tool_path``) and a sphere at the target.
    """
    import meshcat.geometry as mg
    import meshcat.transformations as tf

    lift = np.array([0.0, 0.0, LINE_LIFT if radial else 0.0])
    for robot in robots:
        rec = robot.rec
        for name, points, colour in (
            ("reference_path", rec.tool_ref, REFERENCE_COLOUR),
            ("wafer_path" if radial else "tool_path", rec.tool, robot.colour),
        ):
            viewer[f"{robot.node}/{name}"].set_object(_line(points + lift, colour))
    target = robots[0].rec.tool_ref[-1]
    station = viewer[f"{ROOT}/target"]
    material = mg.MeshLambertMaterial(color=_rgb(TARGET_COLOUR), opacity=TARGET_OPACITY)
    if radial:
        station.set_object(mg.Cylinder(0.002, TARGET_RADIUS), material)
        upright = tf.rotation_matrix(math.pi / 2, [1, 0, 0])  # three.js cylinders lie along y
        station.set_transform(tf.translation_matrix([target[0], target[1], target[2] - 0.004]) @ upright)
    else:
        station.set_object(mg.Sphere(TARGET_SPHERE), material)
        station.set_transform(tf.translation_matrix(target))


def _set_camera(viewer: meshcat.Visualizer, points: np.ndarray, radial: bool) -> None:
    """Centre the workspace spanned by ``points`` (m, base frame) in the view and frame it.

    The orbit controls look at the world origin whatever ``/Cameras/default`` says, so the
    drawing, grid and axes are shifted by −centre and the camera placed at an offset from there.
    ``radial``: the wafer arm's plane, centred at the base's height, with room for the station.
    """
    import meshcat.transformations as tf

    low, high = points.min(axis=0), points.max(axis=0)
    centre = (low + high) / 2
    if radial:
        centre[2] = 0.0
        radius = float(np.linalg.norm(high - low)) / 2 + TARGET_RADIUS
    else:
        radius = max(CAMERA_MARGIN * float(np.linalg.norm(high - low)) / 2, 0.05)
    shift = tf.translation_matrix(-centre)
    for node in (ROOT, "/Grid", "/Axes"):
        viewer[node].set_transform(shift)
    direction = np.array(CAMERA_DIRECTION) / np.linalg.norm(CAMERA_DIRECTION)
    x, y, z = direction * CAMERA_DISTANCE * radius
    # The camera sits in /Cameras/default/rotated, turned +90° about x (three.js is y-up).
    viewer["/Cameras/default/rotated/<object>"].set_property("position", [float(x), float(z), float(-y)])


def publish(
    viewer: meshcat.Visualizer,
    recordings: Sequence[Recording],
    *,
    speed: float = 1.0,
    fps: int = 60,
    exaggerate: float = 1.0,
) -> meshcat.animation.Animation:
    """Draw the recordings in ``viewer`` and send their motion as a Meshcat animation.

    Replaces whatever an earlier call drew under ``viewer[ROOT]``.

    Parameters
    ----------
    viewer : meshcat.Visualizer
        Where to draw.
    recordings : sequence of Recording
        From :func:`read_recordings` (one robot).
    speed : float
        Simulated seconds per second of playback (1 = real time).
    fps : int
        Animation frames per second of playback.
    exaggerate : float
        Magnification K of the flexible deflection θ_link − θ_rotor (1 = true, 0 = rigid arm).

    Returns
    -------
    meshcat.animation.Animation
        The animation sent; frame k shows simulated time ``frame_times(...)[k]``.
    """
    from meshcat.animation import Animation

    _check_options(speed, fps, exaggerate)
    viewer[ROOT].delete()
    robots = [_Robot(viewer, rec, i) for i, rec in enumerate(recordings)]
    times = frame_times(recordings, speed, fps)
    shown = [r.rec.display_at(times, exaggerate) for r in robots]
    rotor = [r.rec.rotor_at(times) for r in robots]
    radial = all(r.rec.wafer is not None for r in robots)  # the wafer arm, drawn as it always was
    points = [
        _points(r.rec.robot, theta, None if radial else r.visuals).reshape(-1, 3)
        for r, theta in zip(robots, shown, strict=True)
    ]
    if not radial:
        points += [p for r in robots for p in (r.rec.tool, r.rec.tool_ref)]
    _draw_paths(viewer, robots, radial)
    _set_camera(viewer, np.concatenate(points), radial)
    animation = Animation(default_framerate=fps)
    for robot, theta, theta_rotor in zip(robots, shown, rotor, strict=True):
        robot.pose(viewer, theta[0], theta_rotor[0])  # the still scene, before the animation runs
        for k in range(len(times)):
            with animation.at_frame(viewer, k) as frame:
                robot.pose(frame, theta[k], theta_rotor[k])
    viewer.set_animation(animation)
    return animation


# --------------------------------------------------------------------------- viewers
@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Meshcat prints its URL on stdout when it connects: keep it for the caller to show."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield


def _check_server(zmq_url: str) -> None:
    """InputError unless a Meshcat server answers at ``zmq_url`` (meshcat itself would hang)."""
    import zmq

    socket = zmq.Context.instance().socket(zmq.REQ)
    socket.setsockopt(zmq.LINGER, 0)
    socket.setsockopt(zmq.RCVTIMEO, SERVER_TIMEOUT_MS)
    try:
        socket.connect(zmq_url)
        socket.send(b"url")
        socket.recv()
    except zmq.ZMQError as exc:
        raise InputError(f"--zmq-url: no Meshcat server answers at {zmq_url!r} ({exc})") from None
    finally:
        socket.close()


def open_viewer(zmq_url: str | None = None) -> meshcat.Visualizer:
    """A Meshcat visualizer: a new server (it lives as long as Python) or the one at ``zmq_url``."""
    import meshcat

    if zmq_url is not None:
        _check_server(zmq_url)
    with _quiet():
        return meshcat.Visualizer(zmq_url=zmq_url)


def close_viewer(viewer: meshcat.Visualizer) -> None:
    """Disconnect from the server and stop it if this process started it."""
    window = viewer.window
    window.zmq_socket.close(linger=0)
    if window.server_proc is not None:
        window.server_proc.kill()
        window.server_proc.wait()


def _paths(result_dirs: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> list[Path]:
    if isinstance(result_dirs, (str, os.PathLike)):
        return [Path(result_dirs)]
    return [Path(p) for p in result_dirs]


def play(
    result_dirs: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    viewer: meshcat.Visualizer | None = None,
    *,
    speed: float = 1.0,
    fps: int = 60,
    exaggerate: float = 1.0,
    zmq_url: str | None = None,
) -> meshcat.Visualizer:
    """Play result folders in a Meshcat visualizer (for notebooks and scripts).

    Parameters
    ----------
    result_dirs : path or sequence of paths
        Result folders of one robot; the first is drawn solid, the others ghosted.
    viewer : meshcat.Visualizer, optional
        Where to draw; default :func:`open_viewer` (``zmq_url``).
    speed, fps, exaggerate
        See :func:`publish`.
    zmq_url : str, optional
        A running Meshcat server to use when ``viewer`` is not given.

    Returns
    -------
    meshcat.Visualizer
        The viewer; ``viewer.url()`` is the page to open.
    """
    _check_options(speed, fps, exaggerate)
    recordings = read_recordings(_paths(result_dirs))
    if viewer is None:
        viewer = open_viewer(zmq_url)
    publish(viewer, recordings, speed=speed, fps=fps, exaggerate=exaggerate)
    return viewer


def write_html(
    result_dirs: list[Path],
    html: Path,
    *,
    speed: float = 1.0,
    fps: int = 60,
    exaggerate: float = 1.0,
    zmq_url: str | None = None,
) -> Path:
    """Write one self-contained HTML file that plays the results offline.

    About 1 MB for the bundled arm; a robot's meshes are embedded once per result (UR5's add
    about 9 MB, Panda's 14 MB).

    The file is written to a temporary name and renamed. Parameters as :func:`play`; a
    temporary Meshcat server is started (and stopped) unless ``zmq_url`` names a running one,
    whose scene then shows the results too.

    Returns
    -------
    Path
        ``html``.
    """
    from ddrobot.atomic import atomic_write_text

    _check_options(speed, fps, exaggerate)
    recordings = read_recordings(_paths(result_dirs))
    viewer = open_viewer(zmq_url)
    try:
        publish(viewer, recordings, speed=speed, fps=fps, exaggerate=exaggerate)
        text = viewer.static_html()
    finally:
        close_viewer(viewer)
    return atomic_write_text(html, text)
