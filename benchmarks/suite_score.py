"""Score weights (and the baselines) on the validation suite (benchmarks.evaluation.suite_scoring).

    .venv-backend/bin/python benchmarks/suite_score.py [--weights W] --out runs/suite_scores/NAME
        [--split dev|test|all] [--baselines] [--real] [--dtu] [--threads 2]

`--help` lists every option. The code lives in the package so the tests import it.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.evaluation.suite_scoring import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
