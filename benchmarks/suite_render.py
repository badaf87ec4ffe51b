"""Build and render the validation suite's scenes in Cycles (benchmarks.evaluation.suite_scenes).

    .venv/bin/python benchmarks/suite_render.py --out runs/suite [--split dev|test|all] [--kinds K,...]

`--help` lists every option. The code lives in the package so the tests import it.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.evaluation.suite_scenes import main  # noqa: E402

if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(argv))
