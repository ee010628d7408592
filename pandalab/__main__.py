"""Command line: ``python -m pandalab demo`` and ``python -m pandalab train``.

Bad arguments end with exit code 2 and one line on stderr saying what is wrong.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from pandalab import robot
from pandalab._checks import as_seed


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (and exit code 2), not the usage text."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m pandalab",
                     description="The pandalab demonstration and its model training.")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    demo = commands.add_parser("demo", help="one camera-guided pick and place of a box of "
                               "unknown mass around a wall")
    demo.add_argument("--mass", type=float, default=1.0, help="the box's mass [kg] (1.0)")
    demo.add_argument("--x", type=float, default=0.50, help="the box's x [m], 0.40-0.60 (0.50)")
    demo.add_argument("--y", type=float, default=-0.20,
                      help="the box's y [m], -0.30 to -0.10 (-0.20)")
    demo.add_argument("--seed", type=int, default=0, help="seed of noise and planning (0)")
    demo.add_argument("--model", choices=("learned", "true"), default="learned",
                      help="the controller's arm model (learned)")
    demo.add_argument("--html", metavar="FILE", help="write the meshcat replay to FILE")
    demo.add_argument("--gui", action="store_true", help="show PyBullet's window")
    train = commands.add_parser("train", help="rerun the modeling experiments and write the "
                                "learned model shipped with the package")
    train.add_argument("--out", metavar="DIR", help="output folder (the package's data)")
    train.add_argument("--seed", type=int, default=0, help="seed (0)")
    return parser


def _check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse bad arguments (exit code 2, one line) before anything runs or is drawn."""
    try:
        as_seed(args.seed, "--seed")
    except ValueError as error:
        parser.error(str(error))
    if args.command != "demo":
        return
    if not 0 < args.mass <= 10.0:
        parser.error(f"--mass {args.mass} is outside (0, 10] kg "
                     f"(the rated payload is {robot.RATED_PAYLOAD_KG} kg)")
    from pandalab import task

    try:    # the check pick_and_place makes, before the progress bar starts
        task.check_object_xy([args.x, args.y])
    except ValueError as error:
        parser.error(f"--x/--y: {error}")


def _demo(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from pandalab import task, viz

    bar = tqdm(total=len(task.PHASES), desc="pick and place", unit="phase")

    def advance(phase: str) -> None:
        bar.n = task.PHASES.index(phase)
        bar.set_postfix_str(phase)
        bar.refresh()

    result = task.pick_and_place([args.x, args.y], args.mass, seed=args.seed, progress=advance,
                                 model=args.model, gui=args.gui)
    bar.n = len(task.PHASES) if result.success else bar.n
    bar.close()
    print(result.summary())
    for name, timing in result.phases.items():
        print(f"  {name:9s} {timing.sim_s:5.2f} s simulated, {timing.wall_s:5.2f} s wall")
    if args.html:
        log = result.log
        path = viz.write_replay(args.html, log.t, log.q, fingers=log.fingers,
                                boxes=[viz.BoxTrack(**b) for b in result.replay_boxes()])
        print(f"replay written to {path}")
    return 0 if result.success else 1


def _train(args: argparse.Namespace) -> int:
    from pandalab.learning import pretrained

    report = pretrained.train(args.out or pretrained.DATA_DIR, seed=args.seed)
    for key, value in report.items():
        print(f"{key:30s} {value}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    _check(parser, args)
    try:
        return _demo(args) if args.command == "demo" else _train(args)
    except ValueError as error:
        parser.error(str(error))


if __name__ == "__main__":
    sys.exit(main())
