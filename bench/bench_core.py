"""DMP and OCP speed: fit and generate timings, the full reconstruction sweep, and one
generalize call from a 36-demo model (issue targets: sweep of 7,652 movements × K = 3…11
under 30 s per encoder on 2 cores; generalize from 36 demos under 2 ms).

    python bench/bench_core.py [--movements 7652] [--encoders dmp,ocp]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from motion_primitives_ros import make_encoder
from motion_primitives_ros.metrics import rmse
from motion_primitives_ros.synthetic import human_like_set


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--movements", type=int, default=7652)
    parser.add_argument("--encoders", default="dmp,ocp")
    args = parser.parse_args()
    movements = human_like_set(args.movements, seed=0)
    print(f"{len(movements)} human-like movements, mean {np.mean([m.num_samples for m in movements]):.1f} samples")
    for name in args.encoders.split(","):
        sweep_start = time.perf_counter()
        print(f"\n{name}: K   fit/movement   generate/call   median RMSE")
        for kernels in range(3, 12):
            encoder = make_encoder(name, kernels)
            started = time.perf_counter()
            models = encoder.fit_each(movements)
            fitted = time.perf_counter()
            errors = [rmse(model.generate(), demo) for model, demo in zip(models, movements)]
            generated = time.perf_counter()
            print(f"     {kernels:2d}   {(fitted - started) / len(movements) * 1e6:8.1f} µs   "
                  f"{(generated - fitted) / len(movements) * 1e6:8.1f} µs   {np.median(errors) * 1e3:7.3f} mm")
        print(f"   full sweep (fit + generate + error, 9 values of K): {time.perf_counter() - sweep_start:.1f} s")

        demos = movements[:36]
        model = make_encoder(name, 11).fit(demos)
        rng = np.random.default_rng(1)
        goals = demos[0].start + rng.uniform([-0.3, 0.05, 0.0], [0.3, 0.3, 0.08], (200, 3))
        latencies = []
        for goal in goals:
            started = time.perf_counter()
            model.generate(demos[0].start, goal)
            latencies.append(time.perf_counter() - started)
        print(f"   generalize from 36 demos (K = 11): median {np.median(latencies) * 1e3:.3f} ms, "
              f"p99 {np.percentile(latencies, 99) * 1e3:.3f} ms")


if __name__ == "__main__":
    main()
