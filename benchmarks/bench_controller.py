"""Controller speed benchmark (same implementation as ``platoonmpc bench``).

Run ``python benchmarks/bench_controller.py [--json] [--quick]`` from the repository root.
"""

import sys

from platoonmpc.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
