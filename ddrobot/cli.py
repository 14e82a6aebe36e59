"""The ``ddrobot`` command line (DESIGN.md §7). User mistakes: one line on stderr, exit code 2."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

import numpy as np

from ddrobot.errors import InputError


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise InputError(f"{self.prog}: {message}")


def _floats(field: str, n: int) -> Callable[[str], np.ndarray]:
    def parse(text: str) -> np.ndarray:
        try:
            values = np.array([float(v) for v in text.split(",")])
        except ValueError:
            values = np.array([])
        if values.shape != (n,) or not np.all(np.isfinite(values)):
            raise argparse.ArgumentTypeError(f"{field} {text!r} is not {n} comma-separated numbers")
        return values

    return parse


def _cmd_info(args: argparse.Namespace) -> int:
    from ddrobot.model import RobotModel
    from ddrobot.payload import TABLE_I_WAFER_INERTIA, Payload
    from ddrobot.summary import format_summary, model_summary

    payload = None
    if args.payload_mass is not None or args.payload_inertia is not None:
        mass = Payload().mass if args.payload_mass is None else args.payload_mass
        inertia = args.payload_inertia
        if inertia is None:
            inertia = 0.0 if mass == 0 else TABLE_I_WAFER_INERTIA
        payload = Payload(mass=mass, inertia=inertia)
    model = RobotModel.from_urdf(args.urdf, payload=payload)
    if args.theta is not None and args.theta.shape != (model.nq,):
        raise InputError(f"--theta: the robot has {model.nq} motors, got {args.theta.size} values")
    summary = model_summary(model, args.theta)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = _Parser(prog="ddrobot", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    info = sub.add_parser("info", help="dynamic summary of a robot at one configuration")
    info.add_argument("--urdf", help="URDF file (default: the bundled wafer handler)")
    info.add_argument("--payload-mass", type=float, metavar="KG", help="payload mass, kg")
    info.add_argument("--payload-inertia", type=float, metavar="KGM2", help="payload CG inertia, kg m²")
    info.add_argument("--theta", type=_floats("--theta", 2), metavar="T1,T2", help="motor angles, rad")
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(func=_cmd_info)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code."""
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args))
    except InputError as exc:
        print(f"ddrobot: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ddrobot: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
