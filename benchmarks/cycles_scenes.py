"""Build the Cycles validation scenes with exact ground truth (benchmarks.evaluation.cycles_scenes).

    .venv/bin/python benchmarks/cycles_scenes.py [--out runs/cycles_val] ...

`--help` lists every option. The code lives in the package so the tests import it.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.evaluation.cycles_scenes import main  # noqa: E402

if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(argv))
