"""Validation on the Cycles scenes against exact ground truth (benchmarks.evaluation.validation).

    .venv-backend/bin/python benchmarks/validate.py [--scenes runs/cycles_val] [--weights PATH]
        [--out runs/validate] [--ablation] [--nerf [PATH]] [--threads 2] [--device auto]

`--help` lists every option. The code lives in the package so the tests import it.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.evaluation.validation import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
