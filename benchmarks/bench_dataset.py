"""Dataset throughput: generation (1 vs 2 workers), processing, loader. Prints one JSON object.

Usage: python benchmarks/bench_dataset.py [--episodes N] [--frames F] [--sensor NAME] ...
"""

from __future__ import annotations

import argparse
import json

from tacdex.datasets.bench import add_arguments, bench_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    print(json.dumps(bench_dataset(parser.parse_args()), indent=1))


if __name__ == "__main__":
    main()
