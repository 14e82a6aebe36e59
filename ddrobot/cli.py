"""The ``ddrobot`` command line (README.md). User mistakes: one line on stderr, exit code 2.

SIGINT (Ctrl-C) and SIGTERM stop a command with exit code 130 and 143 (128 + the signal): files
are written atomically, so nothing left behind looks complete, and a rerun of a sweep resumes. A
second signal while the first one is handled ends the process at once.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import numpy as np

from ddrobot.errors import ClusterLost, InputError

__all__ = ["build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise InputError(f"{self.prog}: {message}")


def _floats(field: str, n: int | None = None) -> Callable[[str], np.ndarray]:
    """A parser of ``n`` (None: any number of) comma-separated finite numbers."""

    def parse(text: str) -> np.ndarray:
        try:
            values = np.array([float(v) for v in text.split(",")])
        except ValueError:
            values = np.array([])
        if (n is not None and values.shape != (n,)) or not values.size or not np.all(np.isfinite(values)):
            count = "" if n is None else f"{n} "
            raise argparse.ArgumentTypeError(f"{field} {text!r} is not {count}comma-separated numbers")
        return values

    return parse


def _cmd_info(args: argparse.Namespace) -> int:
    from ddrobot.model import RobotModel
    from ddrobot.payload import TABLE_I_WAFER_INERTIA, Payload, write_payload_urdf
    from ddrobot.summary import format_summary, model_summary

    payload = None
    if any(v is not None for v in (args.payload_mass, args.payload_inertia, args.payload_offset)):
        mass = Payload().mass if args.payload_mass is None else args.payload_mass
        inertia = args.payload_inertia
        if inertia is None:
            inertia = 0.0 if mass == 0 else TABLE_I_WAFER_INERTIA
        payload = Payload(mass=mass, inertia=inertia, offset=args.payload_offset or 0.0)
    if args.write_urdf is not None:
        from pathlib import Path

        from ddrobot.atomic import check_folder, writing

        if payload is None:
            raise InputError("--write-urdf: give the payload to write (--payload-mass/-inertia/-offset)")
        if Path(args.write_urdf).is_dir():
            raise InputError(f"--write-urdf: {args.write_urdf!r} is not allowed; it is a folder, give a file")
        check_folder(Path(args.write_urdf).parent, "--write-urdf")
        with writing(Path(args.write_urdf).parent, "--write-urdf"):
            written = write_payload_urdf(payload, args.write_urdf, args.urdf)
        print(f"payload URDF written: {written}", file=sys.stderr)
    urdf, options = args.urdf, {}
    if args.example is not None:
        from ddrobot.examples import example

        if urdf is not None:
            raise InputError(f"--example: {args.example!r} is not allowed with --urdf; give one")
        path, entry = example(args.example)
        urdf, options = path, {"tool_frame": entry.tool_frame, "locked_joints": entry.locked_joints}
    model = RobotModel.from_urdf(urdf, payload=payload, **options)
    if args.theta is not None and args.theta.shape != (model.nq,):
        raise InputError(
            f"--theta: {args.theta.size} values is not allowed; the robot has {model.nq} motors "
            f"({', '.join(model.motor_names)})"
        )
    summary = model_summary(model, args.theta)
    from ddrobot import scenario as sc
    from ddrobot.defaults import chosen, format_chosen

    robot_key = {"robot.example": args.example} if args.example is not None else {}
    if urdf and args.example is None:
        robot_key = {"robot.urdf": str(urdf)}
    summary["defaults"] = chosen(sc.resolve(None, robot_key))  # the robot's own (the paper's: bundled arm)
    text = format_summary(summary) + "\n" + format_chosen(summary["defaults"])
    print(json.dumps(summary, indent=2) if args.json else text)
    return 0


def _summary_lines(metrics: dict) -> str:
    def motors(values: list[float] | None, scale: float = 1.0, unit: str = "") -> str:
        return "n/a" if values is None else ", ".join(f"{scale * v:.4g}" for v in values) + unit

    def opt(value: float | None, scale: float, unit: str) -> str:
        return "never" if value is None else f"{scale * value:.4g} {unit}"

    n = len(metrics["tracking_error_rms"])
    wafer = "wafer_error_peak_m" in metrics
    point = "wafer" if wafer else "tool"
    settling = metrics["settling_time_s" if wafer else "tool_settling_time_s"]
    move_settle = metrics["move_and_settle_time_s" if wafer else "tool_move_and_settle_time_s"]
    lines = [
        f"feedback            {metrics['feedback']}"
        + (f"  DIVERGED at {metrics['diverged_at_s']:.4f} s" if metrics["diverged"] else ""),
        f"tracking error RMS  {motors(metrics['tracking_error_rms'], 1e3, ' mrad (mm on a prismatic axis)')}"
        f"  (motor 1 to {n})",
        f"tracking error peak {motors(metrics['tracking_error_peak'], 1e3, ' mrad')}",
        f"{point} error peak    {metrics[f'{point}_error_peak_m'] * 1e3:.4g} mm"
        + ("" if wafer else f" (frame of robot.tool_frame; RMS {metrics['tool_error_rms_m'] * 1e3:.4g} mm)"),
        f"settling (0.1 mm)   {opt(settling, 1e3, 'ms after the move')}",
        f"move and settle     {opt(move_settle, 1.0, 's (±50 µm)')}",
        f"peak twist          {motors(metrics['peak_twist_rad'], 1e3, ' mrad')}",
        f"peak / RMS torque   {motors(metrics['peak_torque'])} / {motors(metrics['rms_torque'])} N m (N)",
    ]
    if wafer:
        lines.append(
            f"wafer acceleration  {metrics['peak_wafer_acceleration']:.3g} m/s² peak (slip above "
            f"{metrics['wafer_acceleration_limit']:.3g}: {'SLIPS' if metrics['wafer_slip'] else 'ok'})"
        )
    lines += [
        "velocity error RMS  "
        + "; ".join(f"{k} {motors(v, 1.0)}" for k, v in metrics["velocity_error_rms"].items())
        + " rad/s",
        f"wall time           {metrics['wall_time_s']:.2f} s for {metrics['sim_time_s']:.2f} s simulated"
        f" ({metrics['real_time_factor']:.2f}× real time)",
    ]
    steps = metrics.get("substeps")
    integration = f"RK4 × {steps['substeps']} substeps ({steps['rule']})" if steps else "scipy's integrator"
    lines.append(f"engine              {metrics['engine']}, {integration}")
    return "\n".join(lines)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from ddrobot import scenario as sc
    from ddrobot.atomic import check_folder, writing
    from ddrobot.results import write_result
    from ddrobot.simulation import choose_engine, compile_kernels, simulate

    overrides = list(args.set or [])
    if args.feedback is not None:
        overrides.append(f"controller.feedback={json.dumps(args.feedback)}")
    check_folder(args.out)  # before any work, not after it
    compile_kernels(engine="c")  # resolving the scenario calls numba kernels: a compile is announced
    scenario = sc.load(args.scenario, overrides)
    if choose_engine(scenario["sim"]) == "numba":
        compile_kernels()  # the whole numba loop, announced: not part of the run's wall time
    result = simulate(scenario, progress=not args.json and sys.stderr.isatty())
    with writing(args.out):
        folder = write_result(args.out, result.metrics, result.timeseries, scenario)
    if args.json:
        print(json.dumps({"schema": "ddrobot.result/1", **result.metrics}, indent=2))
    else:
        print(_summary_lines(result.metrics))
        print(f"result              {folder}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from ddrobot import scenario as sc
    from ddrobot.atomic import check_folder
    from ddrobot.export import PRECISIONS, write_export
    from ddrobot.simulation import build_robot, build_servo

    if args.precision not in PRECISIONS:  # argparse's choices say so too; a caller of main may not
        raise InputError(
            f"--precision: {args.precision!r} is not allowed; use one of {', '.join(PRECISIONS)}"
        )
    scenario = sc.load(args.scenario, list(args.set or []))
    check_folder(args.out)  # before the servo is built and traced, not after it
    servo = build_servo(scenario, build_robot(scenario, controller=True))
    folder = write_export(scenario, servo, args.out, args.precision)
    print(f"C servo ({args.precision}) in {folder}: ddr_servo.h, ddr_servo.c, README.md")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ddrobot.atomic import check_folder, writing
    from ddrobot.reproduce import reproduce
    from ddrobot.sweep import check_workers

    check_workers(args.workers)
    check_folder(args.out)
    for name in ("metrics.json", "report.html"):  # an interrupted rerun must not look complete
        (Path(args.out) / name).unlink(missing_ok=True)
    with writing(args.out):
        report = reproduce(args.out, workers=args.workers, progress=sys.stderr.isatty(), quick=args.quick,
                           overrides=args.set or [], scenario=args.scenario)  # fmt: skip
    metrics = json.loads((report.parent / "metrics.json").read_text())
    claims = metrics["claims"]
    ti, sv = claims["tracking_improvement"], claims["synthetic_vs_best_other"]
    verdict = {True: "holds", False: "FAILS"}
    print(
        f"tracking improvement RMS  {', '.join(f'{v:.1f}' for v in ti['rms'])}  "
        f"(≥ {ti['rms_threshold']:g}: {verdict[ti['holds']]})"
    )
    print(
        f"tracking improvement peak {', '.join(f'{v:.1f}' for v in ti['peak'])}  "
        f"(≥ {ti['peak_threshold']:g}: {verdict[ti['peak_holds']]})"
    )
    print(
        f"synthetic / best other    {', '.join(f'{v:.2f}' for v in sv['value'])}  "
        f"(< {sv['threshold']:g}: {verdict[sv['holds']]})"
    )
    svr = claims["synthetic_vs_best_other_rigid"]
    print(
        f"  vs rigid-body velocity  {', '.join(f'{v:.2f}' for v in svr['value'])}  "
        f"(< {svr['threshold']:g}: {verdict[svr['holds']]})"
    )
    print(f"{metrics['runs']} runs in {metrics['wall_time_s']:.0f} s")
    print(f"report: {report.resolve()}")
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    from ddrobot import scenario as sc
    from ddrobot.analysis import analyze, operating_point
    from ddrobot.atomic import check_folder, writing
    from ddrobot.simulation import build_robot

    scenario = sc.load(args.scenario, list(args.set or []))
    # the configuration: radius and direction on the radial arm, --theta (N values) on any robot
    robot = build_robot(scenario, controller=False)
    names = ", ".join(robot.motor_names)
    if args.theta is not None:
        if args.radius is not None or args.direction is not None:
            raise InputError("--theta: give either --theta or --radius/--direction, not both")
        try:
            values = [float(v) for v in args.theta.split(",")]
        except ValueError:
            raise InputError(f"--theta: {args.theta!r} is not allowed; {robot.nq} comma-separated numbers, "
                             f"one per motor ({names})") from None  # fmt: skip
        if len(values) != robot.nq:
            raise InputError(f"--theta: {len(values)} values given; the robot has {robot.nq} motors "
                             f"({names}): give {robot.nq} comma-separated values (rad; m on a prismatic "
                             "axis)")  # fmt: skip
        where = {"theta": np.array(values)}
    elif not robot.is_radial_arm:
        for flag, value in (("--radius", args.radius), ("--direction", args.direction)):
            if value is not None:
                raise InputError(f"{flag}: the robot ({names}) has no radial kinematics (the belt-driven "
                                 "wafer arm's); give its configuration with --theta, or none for the "
                                 "neutral one")  # fmt: skip
        where = {}
    else:
        lo, hi = robot.arm.reach
        if args.radius is not None and not lo < args.radius < hi:
            raise InputError(
                f"--radius: {args.radius:g} m is not allowed; inside the workspace, {lo:.4g} < r < {hi:.4g} m"
            )
        if args.direction is not None and not np.isfinite(args.direction):
            raise InputError(f"--direction: {args.direction} is not allowed; a finite angle in rad")
        where = {"radius": args.radius, "direction": args.direction}
    try:
        operating_point(robot, **where)
    except InputError as exc:
        raise InputError(f"--{exc}") from None  # "theta: ..." or "radius: ..."
    if not 0 < args.phase_margin < 90:
        raise InputError(f"--phase-margin: {args.phase_margin:g} is not allowed; degrees, 0 < value < 90")
    if not 0 < args.max_ms < 40:
        raise InputError(f"--max-ms: {args.max_ms:g} is not allowed; dB, 0 < value < 40")
    check_folder(args.out)
    with writing(args.out):
        summary = analyze(scenario, args.out, **where, phase_margin_deg=args.phase_margin,
                          sensitivity_peak_db=args.max_ms, quick=args.quick)  # fmt: skip
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    motors = summary["motors"]
    n, k = len(motors["names"]), motors["shown"] - 1
    print(
        f"linearized {summary['configuration']}; controller model / truth (M̂⁻¹M)_ii = "
        + ", ".join(f"{r:.3f}" for r in summary["model_ratio"])
    )
    if any(summary["gravity"]["holding_torque"]):
        held = zip(summary["gravity"]["holding_torque"], motors["efforts"], strict=True)
        print("gravity: held at rest by " + ", ".join(f"{t:.3g} {e}" for t, e in held)
              + " (its stiffness in the plant and in the computed torque)")  # fmt: skip
    for name, loop in summary["loop"].items():
        worst = loop["least_damped"][0] if loop["least_damped"] else None
        mode = (
            ""
            if worst is None
            else f"; least damped {worst['frequency_hz']:.1f} Hz, ζ = {worst['damping']:.3f}"
        )
        print(
            f"{name:<17} {'stable' if loop['stable'] else 'UNSTABLE'} "
            f"(max |z| = {loop['spectral_radius']:.5f}){mode}"
        )
    def num(values: list[float | None], fmt: str) -> str:
        return ", ".join("none" if v is None else format(v, fmt) for v in values)

    listed = ", ".join(f"{i + 1} {name}" for i, name in enumerate(motors["names"]))
    print(f"margins, loop broken at each motor's torque (motor {listed}; gain: up at the upper -180° "
          "crossing, down at the lower one):")  # fmt: skip
    for name, m in summary["margins"].items():
        s = summary["sensitivity"][name]
        stable = summary["loop"][name]["stable"]
        unstable = "" if stable else " (closed loop UNSTABLE: margins of its crossings only)"
        print(
            f"{name:<17} phase {num(m['phase_deg'], '.1f')} deg at {num(m['gain_crossover_hz'], '.1f')} Hz; "
            f"gain up {num(m['gain_db'], '.1f')} dB at {num(m['phase_crossover_hz'], '.0f')} Hz, "
            f"down {num(m['gain_reduction_db'], '.1f')} dB at "
            f"{num(m['lower_phase_crossover_hz'], '.1f')} Hz; "
            f"delay {num(m['delay_ms'], '.2f')} ms; Ms {num(s['peak_db'], '.1f')} dB{unstable}"
        )
    print("balanced disk margins (gain and phase at once; skew 0): each loop perturbed alone, the others "
          "closed | every loop perturbed at once:")  # fmt: skip

    def disk(x: dict) -> str:
        gain = "gain 0..inf" if x["gain_upper_db"] is None else f"±{x['gain_upper_db']:.2f} dB"
        return f"±{x['phase_deg']:.1f}° {gain}"

    for name, d in summary.get("disk_margins", {}).items():
        if not d["stable"]:
            print(f"{name:<17} none (closed loop UNSTABLE)")
            continue
        ml = d["multiloop"]
        each = ", ".join(disk(x) for x in d["loop_at_a_time"])
        print(f"{name:<17} {each} | {disk(ml)} (at {ml['at_hz']:.1f} Hz)")
    for name, marks in summary["estimators_with_model_error"].items():
        at = marks["5_hz"]
        print(
            f"{name:<17} at 5 Hz: gain {at['gain_db'][k]:+.2f} dB, phase {at['phase_deg'][k]:+.1f}° "
            f"(motor {k + 1})"
        )
    if motors["point"] == "wafer":
        print("radial reference step (linearized, no feedforward), wafer:")
    else:
        print(f"reference step of motor {k + 1} (linearized, no feedforward), its link position:")
    for name, step in summary["reference_step"].items():
        r = step["radial"] if motors["point"] == "wafer" else step["motor"][k]
        text = ("linearly unstable" if step["unstable"] else
                f"overshoot {r['overshoot_pct']:.1f} %, rise {num([r['rise_time_ms']], '.1f')} ms, "
                f"settles into 2 % in {num([r['settling_time_ms']], '.0f')} ms")  # fmt: skip
        print(f"{name:<17} {text}")
    unit = motors["units"][k]
    print(f"tracking a 2 Hz motor-{k + 1} reference, |link error| per {unit} (computed-torque feedforward; "
          "compliance feedforward as the scenario has it / without):")  # fmt: skip
    for name, tr in summary["tracking"].items():
        if tr["unstable"]:
            print(f"{name:<17} linearly unstable")
            continue
        i = tr["frequency_hz"].index(2.0)
        with_ff, without = tr["link_rad_per_rad"][i][k], tr["link_without_feedforward_rad_per_rad"][i][k]
        print(f"{name:<17} {with_ff:.2e} / {without:.2e}")
    guide = summary["guidance"]
    if guide is None:
        print("tuning guidance: skipped (--quick)")
    else:
        crit = guide["criteria"]
        print(f"tuning guidance for {guide['variant']} (stable, phase margin ≥ "
              f"{crit['phase_margin_deg']:g}°, Ms ≤ {crit['sensitivity_peak_db']:g} dB at each of the {n} "
              "motors; one parameter at a time):")  # fmt: skip
        for line in guide["statements"]:
            print(f"  - {line}")
    for note in summary["notes"]:
        print(f"note: {note}")
    print(f"analysis: {args.out}/analysis.json, estimators.png, poles.png, loop.png, sensitivity.png, "
          "compliance.png, steps.png, tracking.png")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from ddrobot.bench import render, run_bench
    from ddrobot.sweep import check_workers

    check_workers(args.workers)
    figures = run_bench(quick=args.quick, workers=args.workers)
    print(json.dumps(figures, indent=2) if args.json else render(figures))
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from ddrobot.sweep import execute

    run = execute(args.spec, args.out, workers=args.workers, scheduler=args.scheduler, force=args.force)
    print(run.report())
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from ddrobot.replay import replay_to_folder

    summary = replay_to_folder(
        args.log, args.out, scenario_file=args.scenario, overrides=args.set or [], controller=args.controller
    )
    print(f"replayed {summary['samples']} samples at {summary['rate_hz']:.6g} Hz from {summary['source']}")
    for name, diff in summary["max_difference_to_logged"].items():
        print(f"  {name:<10} max |replayed - logged| {diff:.3g} rad/s")
    print(f"replay   {args.out}/replay.parquet, replay.png, replay.json")
    return 0


def _cmd_excite(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ddrobot import scenario as sc
    from ddrobot.atomic import check_folder, writing
    from ddrobot.excite import check_options, design_excitation, write_excitation

    options = {
        "harmonics": args.harmonics, "frequency_hz": args.frequency_hz, "periods": args.periods,
        "torque_fraction": args.torque_fraction, "max_velocity": args.max_velocity,
        "max_excursion": args.max_excursion, "flex_acceleration": args.flex_acceleration,
        "maxiter": args.maxiter,
    }  # fmt: skip
    check_options(options)  # the flags first: they need no scenario
    scenario = sc.load(args.scenario, args.set or [])
    check_options(options, scenario)  # the run's length at the scenario's servo rate
    check_folder(args.out)  # before the design, not after it
    design = design_excitation(scenario, **options)
    source = args.scenario or str(sc.PAPER_SCENARIO)
    with writing(args.out):
        paths = write_excitation(design, scenario, source, Path(args.out), args.set or [])
    print(f"excitation: {design.move.duration:g} s ({design.move.fourier_duration:g} s Fourier, "
          f"{len(design.move.flex_motors)} multisine segments), base-regressor condition number "
          f"{design.condition:.4g} (columns normalized; {design.condition_raw:.4g} raw), peak torque "
          f"{', '.join(f'{v:.3g}' for v in design.peak_torque)} N m")  # fmt: skip
    print(f"scenario  {paths['scenario']}  (ddrobot simulate {paths['scenario']} --out DIR)")
    print(f"reference {paths['reference']}")
    return 0


def _cmd_identify(args: argparse.Namespace) -> int:
    from ddrobot.atomic import check_folder, writing
    from ddrobot.identify import check_options, identify_to_folder

    options = {
        "cutoff_hz": args.cutoff_hz,
        "min_speed": args.min_speed,
        "ripple": not args.no_ripple,
        "coulomb_smoothing": args.coulomb_smoothing,
        "torque_held": False if args.torque_sampled else None,  # None: held, unless a current loop's lag
    }
    check_options(options)
    check_folder(args.out)  # before the fit, not after it
    with writing(args.out):
        info = identify_to_folder(args.log, args.out, args.scenario, tuple(args.set or []), **options)
    print(f"identified from {info['log']} ({info['torque_column']}): regressor condition number "
          f"{info['regressor_condition_number']:.4g}")  # fmt: skip
    for name, v in info["base_parameters"].items():
        print(f"  {v['consistent']:>12.6g}  (LS {v['least_squares']:.6g} ± {v['std_error']:.2g})  {name}")
    print(f"  held-out torque RMS error {', '.join(f'{v:.3g}' for v in info['holdout_rms_Nm'])} N m")
    if info["first_mode_hz"]:
        per_motor = ", ".join(f"{m['anti_resonance_hz']:.4g} / {m['resonance_hz']:.4g} Hz"
                              for m in info["modes"].values())  # fmt: skip
        print(f"  first locked-rotor mode {info['first_mode_hz']:.4g} Hz; per motor (anti-resonance / "
              f"resonance): {per_motor}")  # fmt: skip
    else:  # a log of another move: no multisine segments, so no mode, and a poorly excited fit
        print("ddrobot: note: the log is not of `ddrobot excite`'s excitation (no multisine segments): no "
              "flexible mode identified, and the rigid body only as well as the move excites it; give "
              "--scenario DIR/excitation.toml with a drive's log of that excitation", file=sys.stderr)
    print(f"identify {args.out}/identified.urdf, identified.toml, identification.json, torque.png, frf.png")
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    from ddrobot.tune import execute

    run = execute(args.spec, args.out, workers=args.workers, scheduler=args.scheduler, trials=args.trials,
                  force=args.force, progress=sys.stderr.isatty())  # fmt: skip
    print(run.report())
    return 0


def _cmd_throughput(args: argparse.Namespace) -> int:
    from ddrobot.throughput import ThroughputSpec, execute, report_lines

    variants = tuple(v.strip() for v in args.variants.split(",")) if args.variants else None
    families = tuple(f.strip() for f in args.families.split(",")) if args.families else None
    fields = {"variants": variants, "families": families, "trials": args.trials,
              "mode_range": args.mode_range, "seed": args.seed}  # fmt: skip
    spec = ThroughputSpec(**{k: v for k, v in fields.items() if v is not None})
    overrides = list(args.set or [])
    data = execute(args.scenario, args.out, spec, overrides=overrides, progress=sys.stderr.isatty())
    print(report_lines(data))
    print(f"result              {args.out}")
    return 0


def _cmd_play(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from ddrobot.atomic import check_folder, writing
    from ddrobot.playback import close_viewer, play, write_html

    options = {"speed": args.speed, "fps": args.fps, "exaggerate": args.exaggerate, "zmq_url": args.zmq_url}
    if args.html is not None:
        html = Path(args.html)
        if html.is_dir():
            raise InputError(f"--html: {args.html!r} is not allowed; it is a folder, give a file name")
        check_folder(html.parent, "--html")  # before the work, not after it
        with writing(html.parent, "--html"):
            print(f"playback  {write_html(args.results, html, **options)}")
        return 0
    viewer = play(args.results, **options)
    print(f"meshcat   {viewer.url()}", flush=True)
    if viewer.window.server_proc is None:
        return 0  # the running server keeps the scene
    print("serving; press Ctrl-C to stop", flush=True)
    try:  # Ctrl-C or `kill` (SIGTERM, see _signals) ends the serving: the normal way out
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        close_viewer(viewer)


def _cluster_options(parser: argparse.ArgumentParser) -> None:
    """The Dask options of ``sweep`` and ``tune``: an embedded cluster or a running scheduler."""
    parser.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: cores)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="use a running Dask scheduler, tcp://host:port")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand (each handler imports its module when it runs)."""
    parser = _Parser(prog="ddrobot", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    info = sub.add_parser("info", help="dynamic summary of a robot at one configuration")
    info.add_argument("--urdf", help="URDF file (default: the bundled wafer handler)")
    info.add_argument("--payload-mass", type=float, metavar="KG", help="payload mass, kg")
    info.add_argument("--payload-inertia", type=float, metavar="KGM2", help="payload CG inertia, kg m²")
    info.add_argument(
        "--payload-offset",
        type=float,
        metavar="M",
        help="payload CG offset along the end effector from the wafer centre, m",
    )
    info.add_argument("--write-urdf", metavar="FILE", help="also write the URDF with this payload (yourdfpy)")
    info.add_argument("--example", metavar="NAME", help="a robot of example-robot-data (ur5, panda, ...)")
    info.add_argument("--theta", type=_floats("--theta"), metavar="T1,T2,...",
                      help="motor positions, one per motor (rad; m on a prismatic axis)")  # fmt: skip
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(func=_cmd_info)

    simulate = sub.add_parser("simulate", help="run one scenario and write a result folder")
    simulate.add_argument("scenario", nargs="?", help="scenario TOML (default: the paper's radial move)")
    simulate.add_argument(
        "--feedback", help="velocity feedback: raw, conventional, observer, model-correction, notch"
    )
    simulate.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a scenario value, e.g. plant.payload.mass=0.5 (repeatable)",
    )
    simulate.add_argument("--out", required=True, help="result folder")
    simulate.add_argument("--json", action="store_true", help="print the metrics as JSON")
    simulate.set_defaults(func=_cmd_simulate)

    export = sub.add_parser("export", help="the servo controller as C99 for the drive (docs/export.md)")
    export.add_argument("scenario", nargs="?", help="scenario TOML (default: the paper's radial move)")
    export.add_argument("--out", required=True, help="folder: ddr_servo.h, ddr_servo.c, README.md")
    export.add_argument("--precision", choices=("double", "single"), default="double",
                        help="ddr_real: double (the simulation's bits) or single (float)")  # fmt: skip
    export.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value")
    export.set_defaults(func=_cmd_export)

    rep = sub.add_parser("reproduce", help="the paper's experiment: every variant, figures, claims, report")
    rep.add_argument(
        "scenario", nargs="?",
        help="a wafer handler's scenario TOML (default: the paper's; e.g. experiments/z_lift_move.toml)",
    )  # fmt: skip
    rep.add_argument("--out", default="out/paper", help="output folder (default out/paper)")
    rep.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    rep.add_argument("--quick", action="store_true", help="skip the robustness grid and fair comparison")
    rep.add_argument(
        "--set", action="append", metavar="KEY=VALUE",
        help="override a value of the paper's scenario, e.g. plant.flex.reading=distal",
    )  # fmt: skip
    rep.set_defaults(func=_cmd_reproduce)

    an = sub.add_parser("analyze", help="frequency-domain view of the estimators and the loop")
    an.add_argument("scenario", nargs="?", help="scenario TOML (default: the paper's radial move)")
    an.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value")
    an.add_argument("--out", required=True, help="output folder")
    an.add_argument("--radius", type=float, metavar="M",
                    help="the radial wafer arm: wafer radius of the configuration, m (default 0.45: "
                         "mid-stroke)")
    an.add_argument("--direction", type=float, metavar="RAD",
                    help="the radial wafer arm: arm direction of the configuration, rad (default 0)")
    an.add_argument("--theta", metavar="V1,...,VN",
                    help="any robot: the configuration, one value per motor in the URDF's order (rad; m on a "
                         "prismatic axis), e.g. --theta=0,-1.2,1.5,-1.9,-1.57,0 (default: mid-stroke on the "
                         "radial arm, else the neutral configuration, mid-range of each joint)")
    an.add_argument("--phase-margin", type=float, default=30.0, metavar="DEG",
                    help="tuning guidance: smallest phase margin, degrees (default 30)")
    an.add_argument("--max-ms", type=float, default=6.0, metavar="DB",
                    help="tuning guidance: largest sensitivity peak Ms, dB (default 6)")
    an.add_argument("--quick", action="store_true",
                    help="coarser: the loop on 300 frequencies instead of 1200, no tuning guidance (seconds)")
    an.add_argument("--json", action="store_true", help="print the summary as JSON")
    an.set_defaults(func=_cmd_analyze)

    bench = sub.add_parser("bench", help="performance figures")
    bench.add_argument("--json", action="store_true", help="print JSON")
    bench.add_argument("--quick", action="store_true", help="the cheap figures only (seconds; what CI runs)")
    bench.add_argument("--workers", type=int, default=2, metavar="N", help="sweep workers (default 2)")
    bench.set_defaults(func=_cmd_bench)

    play = sub.add_parser(
        "play",
        help="play results in Meshcat (browser) or write an offline HTML file",
        description="Play result folders as a Meshcat animation: the first result solid, the others "
        "ghosted; the robot is shown on its link side, a skeleton follows the rotors.",
    )
    play.add_argument("results", nargs="+", metavar="RESULT_DIR", help="result folders of one robot")
    play.add_argument("--html", metavar="FILE", help="write a self-contained HTML file instead of serving")
    play.add_argument("--speed", type=float, default=1.0, help="simulated seconds per second (default 1)")
    play.add_argument("--fps", type=int, default=60, help="animation frames per second (default 60)")
    play.add_argument(
        "--exaggerate",
        type=float,
        default=1.0,
        metavar="K",
        help="magnify the flexible deflection (link side − rotor) K times (default 1: true)",
    )
    play.add_argument(
        "--zmq-url",
        metavar="URL",
        help="use a running meshcat-server (e.g. tcp://127.0.0.1:6000) and return at once",
    )
    play.set_defaults(func=_cmd_play)

    sweep = sub.add_parser("sweep", help="run a parameter sweep on Dask (resumable)")
    sweep.add_argument("spec", help="sweep spec TOML (see experiments/*_sweep.toml)")
    sweep.add_argument("--out", required=True, help="output folder: spec.toml, results/, summary.html")
    _cluster_options(sweep)
    sweep.add_argument("--force", action="store_true", help="rerun cases that already finished")
    sweep.set_defaults(func=_cmd_sweep)

    replay = sub.add_parser("replay", help="run the velocity estimators on a logged encoder signal")
    replay.add_argument(
        "log",
        help="CSV or Parquet: t (s), theta_encoder.m1 … .mN (rad; m on a prismatic axis); or a result folder",
    )
    replay.add_argument("--scenario", help="scenario TOML (default: the result folder's own, or the paper's)")
    replay.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value")
    replay.add_argument("--controller", action="store_true", help="also run the motion controller (τ, v, d̂)")
    replay.add_argument("--out", required=True, help="output folder: replay.parquet, replay.png, replay.json")
    replay.set_defaults(func=_cmd_replay)

    excite = sub.add_parser("excite", help="an identification trajectory: Fourier series + multisines")
    excite.add_argument("scenario", nargs="?", help="scenario TOML (default: the paper's)")
    excite.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value")
    excite.add_argument("--out", required=True, help="folder: excitation.toml, reference.csv, …")
    excite.add_argument("--harmonics", type=int, default=5, help="harmonics per motor (default 5)")
    excite.add_argument("--frequency-hz", type=float, default=0.2, help="fundamental, Hz (default 0.2)")
    excite.add_argument("--periods", type=int, default=4, help="Fourier periods (default 4)")
    excite.add_argument("--torque-fraction", type=float, default=0.5, help="of the torque limit (0.5)")
    excite.add_argument("--max-velocity", type=float, default=2.0, help="rad/s (m/s) per joint (default 2)")
    excite.add_argument(
        "--max-excursion", type=float, default=0.6,
        help="rad from neutral per revolute joint (default 0.6; a prismatic one uses its travel)",
    )  # fmt: skip
    excite.add_argument("--flex-acceleration", type=float, default=20.0,
                        help="RMS rad/s² of each motor's multisine segment (0 = none; default 20)")
    excite.add_argument("--maxiter", type=int, default=60, help="SLSQP iterations per start (default 60)")
    excite.set_defaults(func=_cmd_excite)

    ident = sub.add_parser("identify", help="the controller's model (rigid body, friction, modes) from a log")
    ident.add_argument("log", help="result folder, or CSV/Parquet: t, theta_encoder.m*, tau_applied.m*")
    ident.add_argument("--scenario", help="scenario TOML (default: the result folder's own, or the paper's)")
    ident.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value")
    ident.add_argument("--out", required=True, help="folder: identified.urdf, .toml, …")
    ident.add_argument("--cutoff-hz", type=float, default=8.0, help="zero-phase low-pass, Hz (default 8)")
    ident.add_argument(
        "--min-speed", type=float, default=0.1,
        help="rad/s: slower samples left out (0.1; per motor at most a tenth of its peak speed)",
    )  # fmt: skip
    ident.add_argument("--coulomb-smoothing", type=float, help="rad/s: tanh(θ̇/this); 0 = sign (scenario's)")
    ident.add_argument("--no-ripple", action="store_true", help="do not fit the torque ripple")
    ident.add_argument(
        "--torque-sampled", action="store_true",
        help="the torque column is sampled at each tick (a measured current), not the command held "
             "from one tick to the next (default: held, so it acts half a period later than logged)",
    )  # fmt: skip
    ident.set_defaults(func=_cmd_identify)

    tune = sub.add_parser("tune", help="robust tuning of every feedback variant on Dask (resumable)")
    tune.add_argument("spec", help="tune spec TOML (see experiments/robust_tuning.toml, docs/tuning.md)")
    tune.add_argument("--out", required=True, help="output folder: journal, tuning.json, best/, summary.html")
    _cluster_options(tune)
    tune.add_argument("--trials", type=int, metavar="N", help="finished trials per variant (default: spec's)")
    tune.add_argument("--force", action="store_true", help="start over in a folder tuned with another spec")
    tune.set_defaults(func=_cmd_tune)

    thr = sub.add_parser(
        "throughput", help="the fastest move and settle that keeps the wafer (docs/throughput.md)"
    )
    thr.add_argument("scenario", nargs="?", help="scenario TOML (default: the paper's experiment)")
    thr.add_argument("--out", required=True, help="output folder: throughput.json, <variant>.toml, plots")
    thr.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    thr.add_argument("--variants", help="comma-separated feedback variants (default: conventional, "
                     "observer, model-correction, notch)")  # fmt: skip
    thr.add_argument("--families", help="comma-separated profile families (default: minimum-jerk, "
                     "ruckig, toppra)")  # fmt: skip
    thr.add_argument("--trials", type=int, metavar="N", help="Optuna trials per variant and family (40)")
    thr.add_argument("--mode-range", type=float, metavar="R",
                     help="relative range of the mode the move must hold over (0.2: ±20 %%)")  # fmt: skip
    thr.add_argument("--seed", type=int, help="Optuna's seed (default 0)")
    thr.set_defaults(func=_cmd_throughput)
    return parser


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived: the command stops with exit code 128 + ``signum``."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _stop_pool_workers() -> None:
    """Terminate this process's multiprocessing workers (``reproduce``'s process pool): alive, they
    would make the pool's shutdown run every queued job first. Dask's workers (a sweep's embedded
    cluster) are left to the cluster, which closes them as the exception unwinds."""
    import multiprocessing

    for proc in multiprocessing.active_children():
        if not proc.name.startswith("Dask"):
            proc.terminate()


# s: a signal ends the process after this long even if its exception was lost (one raised inside
# numba's compiler or a finalizer can be); finished files are atomic, so nothing half-written stays
WATCHDOG_S = 12.0


def _on_signal(signum: int, frame: object) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):  # a second signal: out at once
        signal.signal(sig, lambda s, f: os._exit(128 + s))
    _stop_pool_workers()
    # An exception raised while the interpreter runs a finalizer (e.g. a Dask Future's __del__) is
    # only printed, and the command would go on, waiting on workers the signal also stopped: the
    # watchdog ends the process with the signal's exit code if the command has not by then.
    watchdog = threading.Timer(WATCHDOG_S, os._exit, args=(128 + signum,))
    watchdog.daemon = True
    watchdog.start()
    raise Interrupted(signum)


@contextmanager
def _signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` while the command runs (main thread only)."""
    try:
        previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread: leave the handlers alone
        previous = {}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code."""
    try:
        with _signals():
            args = build_parser().parse_args(argv)
            return int(args.func(args))
    except InputError as exc:
        print(f"ddrobot: error: {exc}", file=sys.stderr)
        return 2
    except ClusterLost as exc:
        print(f"ddrobot: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, Interrupted) else signal.SIGINT
        name = "terminated" if signum == signal.SIGTERM else "interrupted"
        print(f"ddrobot: {name} ({signal.Signals(signum).name}); finished files are kept, none half-written",
              file=sys.stderr)  # fmt: skip
        return 128 + signum


if __name__ == "__main__":
    sys.exit(main())
