"""Throughput benchmark (GitHub issue 5): jaxnav against a vectorised NumPy teacher.

    python experiments/benchmark.py --quick          # about two minutes
    python experiments/benchmark.py --full --out experiments/results/benchmark.json \
        --plot experiments/results/benchmark.png

The same as `jaxnav benchmark ...`; the work is `jaxnav.bench` (`run_benchmark`, `main`).
"""

import sys

from jaxnav.cli._benchmark import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
