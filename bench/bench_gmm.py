"""Figures for the GMM family (issue 4): default ε per K, oscillations vs ε, speed vs `gmr`.

    python bench/bench_gmm.py --derive      # ε scan → DEFAULT_REGULARIZATION (tbgmr.py)
    python bench/bench_gmm.py --compare     # per-fit time and log-likelihood vs gmr 2.0.3
    python bench/bench_gmm.py --batch       # 1,000 fits, K = 11, 83 samples
    python bench/bench_gmm.py               # all three

The ε scan follows the paper's appendix "tbGMR": for every K and ε on a 1-2-5 grid over
[1e-7, 1e-2], reconstruct ``synthetic.human_like_set`` movements and record the median
RMSE, the median end-point error, the median kernel oscillation ratio (|FFT| of the speed
at K cycles over the fundamental) and the median number of extra speed maxima. The
default is the largest ε with median end-point error < 5 mm and oscillation ratio < 0.2;
if none meets the end-point bound, the ε with the smallest median end-point error.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from motion_primitives_ros.encoders.batch import DemoBatch
from motion_primitives_ros.encoders.gmm import fit_gmm, fit_gmm_batch, time_based_labels
from motion_primitives_ros.encoders.tbgmr import (
    OSCILLATION_THRESHOLD,
    TBGMREncoder,
    count_velocity_oscillations,
    kernel_oscillation_ratio,
    time_position_samples,
)
from motion_primitives_ros.metrics import endpoint_error, rmse
from motion_primitives_ros.synthetic import human_like_set

GRID = [m * 10.0**e for e in range(-7, -1) for m in (1, 2, 5)][:-2]  # 1e-7 … 1e-2
ENDPOINT_BOUND_M = 0.005


def derive(count: int, seed: int) -> dict[int, float]:
    demos = human_like_set(count, seed=seed)
    table: dict[int, float] = {}
    print(f"ε scan on human_like_set({count}, seed={seed}); medians over the movements")
    print(f"{'K':>3} {'ε':>8} {'rmse mm':>8} {'end mm':>7} {'osc ratio':>9} {'extra peaks':>11}")
    for k in range(3, 12):
        rows = []
        for epsilon in GRID:
            models = TBGMREncoder(k, regularization=epsilon).fit_each(demos)
            recon = [model.generate() for model in models]
            row = (
                epsilon,
                float(np.median([rmse(r, d) for r, d in zip(recon, demos)])),
                float(np.median([endpoint_error(r, d) for r, d in zip(recon, demos)])),
                float(np.median([kernel_oscillation_ratio(r, k) for r in recon])),
                float(np.median([count_velocity_oscillations(r) for r in recon])),
            )
            rows.append(row)
            print(f"{k:>3} {epsilon:>8.0e} {row[1] * 1e3:>8.2f} {row[2] * 1e3:>7.2f} {row[3]:>9.3f} {row[4]:>11.1f}")
        ok = [r for r in rows if r[2] < ENDPOINT_BOUND_M and r[3] < OSCILLATION_THRESHOLD]
        table[k] = max(r[0] for r in ok) if ok else min(rows, key=lambda r: r[2])[0]
    print("DEFAULT_REGULARIZATION =", {k: float(f"{v:.0e}") for k, v in table.items()})
    return table


def compare(count: int, num_kernels: int, epsilon: float) -> None:
    from gmr import GMM  # test extra

    demos = human_like_set(count, seed=7)
    ours_time, gmr_time, ours_ll, gmr_ll = [], [], [], []
    for demo in demos:
        batch = DemoBatch.of([demo])
        samples = time_position_samples(batch)[0]
        labels = time_based_labels(batch.phase[0], num_kernels)
        start = time.perf_counter()
        mixture = fit_gmm(samples, labels, regularization=epsilon)
        ours_time.append(time.perf_counter() - start)
        ours_ll.append(mixture.log_likelihood(samples))
        initial = fit_gmm(samples, labels, regularization=epsilon, max_iterations=1)  # same start point
        reference = GMM(num_kernels, priors=np.array(initial.priors), means=np.array(initial.means),
                        covariances=np.array(initial.covariances), random_state=0)
        start = time.perf_counter()
        reference.from_samples(samples, n_iter=100)
        gmr_time.append(time.perf_counter() - start)
        from motion_primitives_ros.encoders.gmm import GaussianMixture

        try:
            gmr_ll.append(GaussianMixture(reference.priors / reference.priors.sum(), reference.means,
                                          reference.covariances).log_likelihood(samples))
        except Exception:  # gmr has no regularization: a component may collapse
            gmr_ll.append(float("nan"))
    demo_batch = DemoBatch.of(demos)
    start = time.perf_counter()
    fit_gmm_batch(time_position_samples(demo_batch), time_based_labels(demo_batch.phase, num_kernels),
                  mask=demo_batch.mask, regularization=epsilon, num_components=num_kernels)
    batched = (time.perf_counter() - start) / count
    ours, theirs = np.median(ours_time), np.median(gmr_time)
    print(f"tbGMR fit, K={num_kernels}, ε={epsilon:g}, {count} movements, same time-based start:")
    print(f"  ours  median {ours * 1e3:.2f} ms/fit, median log-likelihood {np.median(ours_ll):.1f}")
    print(f"  gmr   median {theirs * 1e3:.2f} ms/fit, median log-likelihood {np.nanmedian(gmr_ll):.1f} "
          f"(no ε; {int(np.sum(~np.isfinite(gmr_ll)))} collapsed)")
    print(f"  ours batched (fit_each path) {batched * 1e3:.2f} ms/fit: speed-up {theirs / batched:.1f}x")
    print(f"  single-call speed-up {theirs / ours:.1f}x; ours ≥ gmr log-likelihood in "
          f"{np.mean(np.array(ours_ll) >= np.array(gmr_ll) - 1e-6) * 100:.0f} % of fits")


def batch(count: int, num_kernels: int, epsilon: float) -> None:
    demos = [demo.resample(83) for demo in human_like_set(count, seed=5)]
    demo_batch = DemoBatch.of(demos)
    samples = time_position_samples(demo_batch)
    start = time.perf_counter()
    fit = fit_gmm_batch(samples, time_based_labels(demo_batch.phase, num_kernels), mask=demo_batch.mask,
                        regularization=epsilon, num_components=num_kernels)
    elapsed = time.perf_counter() - start
    print(f"batch of {count} fits, K={num_kernels}, 83 samples, ε={epsilon:g}: {elapsed:.2f} s "
          f"({elapsed / count * 1e3:.2f} ms/fit), median iterations {np.median(fit.iterations):.0f}, "
          f"converged {fit.converged.mean() * 100:.0f} %")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--derive", action="store_true")
    parser.add_argument("--compare", action="store_true")
    parser.add_argument("--batch", action="store_true")
    parser.add_argument("--count", type=int, default=100, help="movements in the ε scan")
    parser.add_argument("--seed", type=int, default=2024)
    args = parser.parse_args()
    everything = not (args.derive or args.compare or args.batch)
    if args.derive or everything:
        derive(args.count, args.seed)
    if args.compare or everything:
        compare(100, 11, 1e-6)
        compare(100, 11, 1e-9)  # nearly unregularized, like gmr
    if args.batch or everything:
        batch(1000, 11, 1e-6)


if __name__ == "__main__":
    main()
