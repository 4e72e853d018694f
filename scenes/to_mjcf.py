"""Write the MuJoCo (MJCF) scene of a jaxnav scene file: ``python scenes/to_mjcf.py scenes/tiny.txt -o scenes/tiny.xml``.

A driver, not library code: the library function is ``jaxnav.backends.mjcf.scene_file_xml``.
"""
from __future__ import annotations

import argparse
import sys

from jaxnav.backends.mjcf import scene_file_xml


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python scenes/to_mjcf.py",
                                 description="Write the MuJoCo (MJCF) scene of a jaxnav scene file.")
    ap.add_argument("scene", help="scene file (scenes/*.txt)")
    ap.add_argument("-o", "--out", help="output .xml (default: stdout)")
    ap.add_argument("--theta", type=float, default=0.0, help="initial robot heading (rad)")
    args = ap.parse_args(argv)
    xml = scene_file_xml(args.scene, args.theta)
    if args.out:
        with open(args.out, "w") as f:
            f.write(xml)
    else:
        sys.stdout.write(xml)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
