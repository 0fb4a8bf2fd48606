#!/usr/bin/env python3
"""Dam-break throughput benchmark, one JSON line per size (see jaxsph/bench.py).

    python scripts/bench.py                          # 5k and 20k fluid particles, float32
    python scripts/bench.py --sizes 5000,20000,80000 --dtype float32
"""
import sys

from jaxsph.bench import main
from jaxsph.cli import use_cpu_cores

if __name__ == "__main__":
    use_cpu_cores()  # one XLA host device per core, as `jaxsph bench` does
    sys.exit(main())
