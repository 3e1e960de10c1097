"""Render benchmark: prints one JSON object (see tacdex.sim.benchmark)."""

import json

from tacdex.sim.benchmark import bench_render

if __name__ == "__main__":
    print(json.dumps(bench_render()))
