"""Command line: ``python -m robot_description generate [--params robot.toml] [--out DIR]``."""

from __future__ import annotations

import argparse
import sys

from robot_description.errors import RobotDescriptionError
from robot_description.generate import URDF_DIR, generate
from robot_description.parameters import DEFAULT_PATH, load_parameters


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the process exit code (0 ok, 2 invalid parameters)."""
    parser = argparse.ArgumentParser(prog="python -m robot_description")
    sub = parser.add_subparsers(dest="command", required=True)
    gen = sub.add_parser("generate", help="write the URDF and meshes from robot.toml")
    gen.add_argument("--params", default=str(DEFAULT_PATH), help="parameter file (robot.toml)")
    gen.add_argument("--out", default=str(URDF_DIR), help="output directory")
    args = parser.parse_args(argv)
    try:
        paths = generate(args.out, load_parameters(args.params))
    except RobotDescriptionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {len(paths)} files to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
