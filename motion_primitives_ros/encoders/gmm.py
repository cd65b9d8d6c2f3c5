"""Gaussian mixtures: EM, batched over many independent fits, and regression (GMR).

The shared core of ``tbgmr``, ``tpgmm`` (paper §3.B; DESIGN §4.3) and ``seds`` (§4.4).

A mixture of K Gaussians over D dimensions, ``p(ξ) = Σ_k π_k N(ξ | μ_k, Σ_k)``, is fitted
by expectation-maximization (Dempster et al. 1977; Calinon 2016, §2):

- E-step: responsibilities ``h_nk = π_k N(ξ_n | μ_k, Σ_k) / Σ_l π_l N(ξ_n | μ_l, Σ_l)``,
  computed in the log domain (log-sum-exp) from Cholesky factors ``Σ_k = L_k L_kᵀ``:
  ``log N = −½ (D log 2π + 2 Σ log diag L_k + ||L_k⁻¹ (ξ − μ_k)||²)``;
- M-step with sample weights ``w_n`` (1, or 0 on padding): ``N_k = Σ_n w_n h_nk``,
  ``π_k = N_k / Σ_n w_n``, ``μ_k = Σ_n w_n h_nk ξ_n / N_k``,
  ``Σ_k = Σ_n w_n h_nk (ξ_n − μ_k)(ξ_n − μ_k)ᵀ / N_k + diag(ε)`` — the regularization ε
  (a scalar or one value per dimension, in the squared units of each dimension) is added
  to every covariance diagonal after each M-step, as in the paper's implementation;
- stop when the weighted log-likelihood ``ℓ = Σ_n w_n log p(ξ_n)`` changes by at most
  ``tolerance · |ℓ|`` between two E-steps, or after ``max_iterations`` M-steps.

EM starts with an M-step from hard initial labels: :func:`time_based_labels` (K equal
time slices, Calinon's ``init_GMM_timeBased``, here with the last sample in the last
slice) or :func:`kmeans_labels` for data without a time axis (SEDS over (x, ẋ)).

Every fit runs on a padded batch (B fits × N samples); a single fit is the batch B = 1.
All arrays are handled at once: there is no Python loop over samples, components or
fits, only over EM iterations, and fits that have converged drop out of the batch.

``block_sizes`` restricts covariances to a block-diagonal form, i.e. a product of
independent Gaussians over consecutive groups of dimensions. That is exactly the joint EM
of a task-parameterized GMM over P frames (Calinon 2016, Appendix A), whose E-step uses
``π_k Π_j N(X^(j) | μ_k^(j), Σ_k^(j))``.

GMR (Calinon 2016, §5.1): for inputs ξ^I the conditional of the outputs ξ^O is a mixture
with weights ``β_k ∝ π_k N(ξ^I | μ_k^I, Σ_k^II)``, component means
``μ̂_k = μ_k^O + Σ_k^OI (Σ_k^II)⁻¹ (ξ^I − μ_k^I)`` and covariances
``Σ̂_k = Σ_k^OO − Σ_k^OI (Σ_k^II)⁻¹ Σ_k^IO``; :func:`gmr` returns its mean
``μ̂ = Σ_k β_k μ̂_k`` and covariance ``Σ_k β_k (Σ̂_k + (μ̂_k − μ̂)(μ̂_k − μ̂)ᵀ)``, which
is positive semi-definite by construction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from .base import EncoderError, decode_array, encode_array

LOG_2PI = float(np.log(2.0 * np.pi))
_TINY = float(np.finfo(np.float64).tiny)


class GMMError(EncoderError):
    """Unusable data or settings for a Gaussian mixture; the message names the field."""


# ---------------------------------------------------------------------- the model
@dataclass(frozen=True, eq=False)
class GaussianMixture:
    """``priors`` (K,), ``means`` (K, D), ``covariances`` (K, D, D), read-only copies."""

    priors: np.ndarray
    means: np.ndarray
    covariances: np.ndarray

    def __post_init__(self) -> None:
        priors = np.array(self.priors, dtype=np.float64)
        means = np.array(self.means, dtype=np.float64)
        covariances = np.array(self.covariances, dtype=np.float64)
        if priors.ndim != 1 or priors.size < 1:
            raise GMMError(f"priors: expected shape (K,), got {priors.shape}")
        count = priors.size
        if means.ndim != 2 or means.shape[0] != count:
            raise GMMError(f"means: expected shape ({count}, D), got {means.shape}")
        dim = means.shape[1]
        if covariances.shape != (count, dim, dim):
            raise GMMError(f"covariances: expected shape {(count, dim, dim)}, got {covariances.shape}")
        for name, array in (("priors", priors), ("means", means), ("covariances", covariances)):
            if not np.all(np.isfinite(array)):
                raise GMMError(f"{name}: NaN or inf")
        if np.any(priors < 0) or not np.isclose(priors.sum(), 1.0, rtol=0, atol=1e-9):
            raise GMMError(f"priors: must be non-negative and sum to 1, got sum {priors.sum()!r}")
        for name, array in (("priors", priors), ("means", means), ("covariances", covariances)):
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @property
    def num_components(self) -> int:
        return int(self.priors.size)

    @property
    def dim(self) -> int:
        return int(self.means.shape[1])

    @property
    def num_parameters(self) -> int:
        """Free parameters (paper eq. n_GMM): ``K (D(D + 1)/2 + D) + K − 1``."""
        k, d = self.num_components, self.dim
        return k * (d * (d + 1) // 2 + d) + k - 1

    def log_component_densities(self, samples: np.ndarray) -> np.ndarray:
        """``log π_k + log N(ξ_n | μ_k, Σ_k)`` for samples (N, D) → (N, K)."""
        samples = _check_samples(samples, self.dim)
        return _log_weighted_densities(
            samples[None], self.priors[None], self.means[None], _cholesky(self.covariances[None])
        )[0]

    def log_likelihood(self, samples: np.ndarray) -> float:
        """Total ``Σ_n log p(ξ_n)`` of samples (N, D)."""
        return float(np.sum(_logsumexp(self.log_component_densities(samples), axis=-1)))

    def responsibilities(self, samples: np.ndarray) -> np.ndarray:
        """Posterior ``h_nk`` (N, K) of every component for every sample; rows sum to 1."""
        log_weighted = self.log_component_densities(samples)
        return np.exp(log_weighted - _logsumexp(log_weighted, axis=-1)[:, None])

    def to_state(self) -> dict[str, Any]:
        return {
            "priors": encode_array(self.priors),
            "means": encode_array(self.means),
            "covariances": encode_array(self.covariances),
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any], name: str = "mixture") -> "GaussianMixture":
        try:
            return cls(*(decode_array(state[key], f"{name}.{key}") for key in ("priors", "means", "covariances")))
        except KeyError as exc:
            raise GMMError(f"{name}: missing field {exc}") from None


@dataclass(frozen=True, eq=False)
class BatchFit:
    """The outcome of :func:`fit_gmm_batch`: stacked parameters of B independent fits."""

    priors: np.ndarray  # (B, K)
    means: np.ndarray  # (B, K, D)
    covariances: np.ndarray  # (B, K, D, D)
    log_likelihood: np.ndarray  # (B,) weighted log-likelihood at the last E-step
    iterations: np.ndarray  # (B,) M-steps performed, the initial one included
    converged: np.ndarray  # (B,) True where the tolerance was met

    def __len__(self) -> int:
        return int(self.priors.shape[0])

    def mixture(self, index: int) -> GaussianMixture:
        return GaussianMixture(self.priors[index], self.means[index], self.covariances[index])

    def mixtures(self) -> list[GaussianMixture]:
        return [self.mixture(index) for index in range(len(self))]


# ---------------------------------------------------------------------- initial labels
def time_based_labels(phase: np.ndarray, num_components: int) -> np.ndarray:
    """Labels (…,) of K equal slices of phase ∈ [0, 1]; phase 1 falls in the last slice.

    Works on any shape (e.g. a padded batch (B, N)). Calinon's ``init_GMM_timeBased`` uses
    half-open slices and so leaves the final sample out; here it belongs to slice K − 1.
    """
    phase = np.asarray(phase, dtype=np.float64)
    _check_count(num_components)
    if phase.size and (np.min(phase) < 0.0 or np.max(phase) > 1.0 or not np.all(np.isfinite(phase))):
        raise GMMError("phase: must lie in [0, 1] (time normalized by the movement's duration)")
    return np.minimum((phase * num_components).astype(np.int64), num_components - 1)


def kmeans_labels(
    samples: np.ndarray,
    num_components: int,
    rng: np.random.Generator,
    *,
    max_iterations: int = 50,
    scale: bool = True,
) -> np.ndarray:
    """Hard labels (N,) from k-means (k-means++ seeding, Lloyd iterations); deterministic
    given ``rng``. With ``scale`` the dimensions are first divided by their standard
    deviation, so position (m) and velocity (m/s) weigh alike. Every label is used."""
    samples = _check_samples(samples)
    count = samples.shape[0]
    _check_count(num_components)
    if count < num_components:
        raise GMMError(f"samples: {count} samples cannot form {num_components} clusters")
    if scale:
        spread = samples.std(axis=0)
        samples = (samples - samples.mean(axis=0)) / np.where(spread > 0, spread, 1.0)
    centres = np.empty((num_components, samples.shape[1]))
    centres[0] = samples[rng.integers(count)]
    nearest = np.sum((samples - centres[0]) ** 2, axis=1)
    for index in range(1, num_components):  # k-means++: K draws, each vectorized over samples
        total = nearest.sum()
        choice = rng.choice(count, p=nearest / total) if total > 0 else rng.integers(count)
        centres[index] = samples[choice]
        nearest = np.minimum(nearest, np.sum((samples - centres[index]) ** 2, axis=1))
    labels = np.full(count, -1)
    for _ in range(max_iterations):
        distances = np.sum((samples[:, None, :] - centres[None]) ** 2, axis=2)  # (N, K)
        new_labels = np.argmin(distances, axis=1)
        empty = np.setdiff1d(np.arange(num_components), new_labels)
        for cluster in empty:  # re-seed an empty cluster at the worst-served sample
            worst = int(np.argmax(distances[np.arange(count), new_labels]))
            new_labels[worst] = cluster
            distances[worst] = 0.0
        if np.array_equal(new_labels, labels):
            break
        labels = new_labels
        one_hot = labels[:, None] == np.arange(num_components)[None]
        centres = (one_hot.T @ samples) / one_hot.sum(axis=0)[:, None]
    return labels


# ---------------------------------------------------------------------- EM
def fit_gmm(
    samples: np.ndarray,
    initial_labels: np.ndarray,
    *,
    regularization: float | Sequence[float] | np.ndarray,
    max_iterations: int = 100,
    tolerance: float = 1e-6,
    weights: np.ndarray | None = None,
    num_components: int | None = None,
    block_sizes: Sequence[int] | None = None,
) -> GaussianMixture:
    """EM for one mixture over samples (N, D) from hard labels (N,) in [0, K).

    K is ``num_components`` or ``max(initial_labels) + 1``. See the module docstring.
    """
    samples = _check_samples(samples)
    labels = np.asarray(initial_labels)
    if labels.shape != samples.shape[:1]:
        raise GMMError(f"initial_labels: expected shape ({samples.shape[0]},), got {labels.shape}")
    batch_weights = None if weights is None else np.asarray(weights, dtype=np.float64)[None]
    if batch_weights is not None and batch_weights.shape != labels[None].shape:
        raise GMMError(f"weights: expected shape ({samples.shape[0]},), got {batch_weights.shape[1:]}")
    return fit_gmm_batch(
        samples[None], labels[None], regularization=regularization, max_iterations=max_iterations,
        tolerance=tolerance, weights=batch_weights, num_components=num_components, block_sizes=block_sizes,
    ).mixture(0)


def fit_gmm_batch(
    samples: np.ndarray,
    initial_labels: np.ndarray,
    *,
    regularization: float | Sequence[float] | np.ndarray,
    mask: np.ndarray | None = None,
    weights: np.ndarray | None = None,
    max_iterations: int = 100,
    tolerance: float = 1e-6,
    num_components: int | None = None,
    block_sizes: Sequence[int] | None = None,
) -> BatchFit:
    """B independent EM fits at once on padded samples (B, N, D).

    ``mask`` (B, N) marks real samples (padding gets weight 0); ``weights`` (B, N) are
    optional non-negative sample weights; ``initial_labels`` (B, N) are hard labels in
    [0, K) (ignored on padding). ``regularization`` ε ≥ 0 is a scalar or (D,) and is
    added to every covariance diagonal after each M-step. ``block_sizes`` (summing to D)
    makes covariances block-diagonal (see the module docstring).
    """
    samples = np.asarray(samples, dtype=np.float64)
    if samples.ndim != 3 or samples.shape[1] < 1 or samples.shape[2] < 1:
        raise GMMError(f"samples: expected shape (B, N, D), got {samples.shape}")
    if not np.all(np.isfinite(samples)):
        raise GMMError("samples: NaN or inf")
    batch, count, dim = samples.shape
    labels = np.asarray(initial_labels)
    if labels.shape != (batch, count) or not np.issubdtype(labels.dtype, np.integer):
        raise GMMError(f"initial_labels: expected integers of shape {(batch, count)}, got {labels.dtype} {labels.shape}")
    sample_weights = np.ones((batch, count))
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (batch, count):
            raise GMMError(f"mask: expected shape {(batch, count)}, got {mask.shape}")
        sample_weights = sample_weights * mask
    if weights is not None:
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (batch, count) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise GMMError(f"weights: expected finite non-negative values of shape {(batch, count)}")
        sample_weights = sample_weights * weights
    used = sample_weights > 0
    if num_components is None:
        num_components = int(labels[used].max()) + 1 if np.any(used) else 1
    _check_count(num_components)
    if np.any(used & ((labels < 0) | (labels >= num_components))):
        raise GMMError(f"initial_labels: must lie in [0, {num_components})")
    one_hot = (labels[:, :, None] == np.arange(num_components)) & used[:, :, None]
    occupancy = one_hot.sum(axis=1)
    if np.any(occupancy == 0):
        fit, component = (int(i) for i in np.argwhere(occupancy == 0)[0])
        raise GMMError(
            f"initial_labels: component {component} has no samples in fit {fit}; "
            f"every one of the {num_components} components needs at least one"
        )
    epsilon = _regularization(regularization, dim)
    block_mask = _block_mask(block_sizes, dim)
    if not (isinstance(max_iterations, (int, np.integer)) and max_iterations >= 1):
        raise GMMError(f"max_iterations: expected a positive integer, got {max_iterations!r}")
    if not (np.isfinite(tolerance) and tolerance >= 0):
        raise GMMError(f"tolerance: expected a non-negative number, got {tolerance!r}")

    # EM runs on sufficient statistics: features φ(ξ) = [1, ξ, vec(ξξᵀ)] of the samples,
    # centred per fit (so the moment form loses no precision), make each M-step one
    # matmul Rᵀφ and each E-step one matmul φ·c with c_k = [μᵀPμ, −2Pμ, vec(P)], P = Σ⁻¹.
    centre = np.sum(samples * sample_weights[:, :, None], axis=1) / np.maximum(
        sample_weights.sum(axis=1), _TINY
    )[:, None]
    features = _features(samples - centre[:, None, :])
    priors, means, covariances = _m_step(features, one_hot * sample_weights[:, :, None], epsilon, block_mask)
    log_likelihood = np.full(batch, -np.inf)
    iterations = np.ones(batch, dtype=np.int64)
    converged = np.zeros(batch, dtype=bool)
    active = np.arange(batch)
    phi, w = features, sample_weights
    while active.size:
        log_weighted = _log_weighted_densities_quadratic(
            phi, priors[active], means[active], _cholesky(covariances[active], fits=active)
        )
        peak = np.max(log_weighted, axis=-1, keepdims=True)  # log-sum-exp, one exp per entry
        scaled = np.exp(log_weighted - peak)
        total = np.sum(scaled, axis=-1, keepdims=True)
        current = np.sum(w * (peak + np.log(total))[:, :, 0], axis=1)
        previous = log_likelihood[active]
        done = np.abs(current - previous) <= tolerance * np.abs(current)
        log_likelihood[active] = current
        converged[active] = done
        keep = ~(done | (iterations[active] >= max_iterations))
        if not np.any(keep):
            break
        responsibilities = scaled * (w[:, :, None] / total)
        if not np.all(keep):  # converged fits leave the batch
            active, phi, w, responsibilities = active[keep], phi[keep], w[keep], responsibilities[keep]
        priors[active], means[active], covariances[active] = _m_step(phi, responsibilities, epsilon, block_mask)
        iterations[active] += 1
    means = means + centre[:, None, :]
    return BatchFit(priors, means, covariances, log_likelihood, iterations, converged)


# ---------------------------------------------------------------------- regression
def gmr(
    mixture: GaussianMixture,
    inputs: np.ndarray,
    input_dims: Sequence[int],
    output_dims: Sequence[int],
) -> tuple[np.ndarray, np.ndarray]:
    """Conditional mean (Q, O) and covariance (Q, O, O) of the outputs given inputs (Q, I)."""
    input_dims, output_dims = list(input_dims), list(output_dims)
    if not input_dims or not output_dims:
        raise GMMError("input_dims, output_dims: both must name at least one dimension")
    everything = input_dims + output_dims
    if len(set(everything)) != len(everything) or min(everything) < 0 or max(everything) >= mixture.dim:
        raise GMMError(
            f"input_dims, output_dims: must be distinct dimensions in [0, {mixture.dim}), "
            f"got {input_dims} and {output_dims}"
        )
    inputs = np.asarray(inputs, dtype=np.float64)
    if inputs.ndim == 1 and len(input_dims) == 1:
        inputs = inputs[:, None]
    inputs = _check_samples(inputs, len(input_dims), name="inputs")
    mu_i, mu_o = mixture.means[:, input_dims], mixture.means[:, output_dims]
    cov = mixture.covariances
    s_ii = cov[:, input_dims][:, :, input_dims]  # (K, I, I)
    s_oi = cov[:, output_dims][:, :, input_dims]  # (K, O, I)
    s_oo = cov[:, output_dims][:, :, output_dims]  # (K, O, O)
    chol_ii = _cholesky(s_ii[None])[0]
    # Gain G_k = Σ^OI (Σ^II)⁻¹: solve Σ^II Gᵀ = Σ^IO (Σ^II is SPD; its Cholesky factor gives β).
    gain = np.swapaxes(np.linalg.solve(s_ii, np.swapaxes(s_oi, 1, 2)), 1, 2)  # (K, O, I)
    log_weighted = _log_weighted_densities(inputs[None], mixture.priors[None], mu_i[None], chol_ii[None])[0]
    beta = np.exp(log_weighted - _logsumexp(log_weighted, axis=-1)[:, None])  # (Q, K)
    offsets = inputs[:, None, :] - mu_i[None]  # (Q, K, I)
    component_means = mu_o[None] + np.einsum("koi,qki->qko", gain, offsets)  # (Q, K, O)
    component_covariances = s_oo - gain @ np.swapaxes(s_oi, 1, 2)  # (K, O, O)
    mean = np.einsum("qk,qko->qo", beta, component_means)
    spread = component_means - mean[:, None, :]
    covariance = np.einsum("qk,kop->qop", beta, component_covariances) + np.einsum(
        "qk,qko,qkp->qop", beta, spread, spread
    )
    covariance = 0.5 * (covariance + np.swapaxes(covariance, 1, 2))
    return mean, covariance


# ---------------------------------------------------------------------- internals
def _check_count(num_components: int) -> None:
    if isinstance(num_components, (bool, np.bool_)) or not isinstance(num_components, (int, np.integer)) or num_components < 1:
        raise GMMError(f"num_components: expected a positive integer, got {num_components!r}")


def _check_samples(samples: np.ndarray, dim: int | None = None, name: str = "samples") -> np.ndarray:
    samples = np.asarray(samples, dtype=np.float64)
    if samples.ndim != 2 or samples.shape[0] < 1:
        raise GMMError(f"{name}: expected shape (N, D) with N ≥ 1, got {samples.shape}")
    if dim is not None and samples.shape[1] != dim:
        raise GMMError(f"{name}: expected {dim} columns, got {samples.shape[1]}")
    if not np.all(np.isfinite(samples)):
        raise GMMError(f"{name}: NaN or inf")
    return samples


def _regularization(value: float | Sequence[float] | np.ndarray, dim: int) -> np.ndarray:
    epsilon = np.asarray(value, dtype=np.float64)
    if epsilon.ndim == 0:
        epsilon = np.full(dim, float(epsilon))
    if epsilon.shape != (dim,) or not np.all(np.isfinite(epsilon)) or np.any(epsilon < 0):
        raise GMMError(
            f"regularization: expected a non-negative number or {dim} of them, got {np.asarray(value).tolist()!r}"
        )
    return epsilon


def _block_mask(block_sizes: Sequence[int] | None, dim: int) -> np.ndarray | None:
    if block_sizes is None:
        return None
    sizes = [int(size) for size in block_sizes]
    if any(size < 1 for size in sizes) or sum(sizes) != dim:
        raise GMMError(f"block_sizes: expected positive sizes summing to {dim}, got {list(block_sizes)}")
    block_of = np.repeat(np.arange(len(sizes)), sizes)
    return block_of[:, None] == block_of[None, :]


def _features(samples: np.ndarray) -> np.ndarray:
    """φ(ξ) = [1, ξ, vec(ξξᵀ)] for samples (B, N, D) → (B, N, 1 + D + D²)."""
    batch, count, dim = samples.shape
    outer = (samples[:, :, :, None] * samples[:, :, None, :]).reshape(batch, count, dim * dim)
    return np.concatenate([np.ones((batch, count, 1)), samples, outer], axis=2)


def _m_step(
    features: np.ndarray, weighted_responsibilities: np.ndarray, epsilon: np.ndarray, block_mask: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Priors (B, K), means (B, K, D), covariances (B, K, D, D) from r_nk = w_n h_nk (B, N, K)."""
    dim = epsilon.size
    moments = np.swapaxes(weighted_responsibilities, 1, 2) @ features  # (B, K, 1 + D + D²)
    mass = moments[:, :, 0]
    priors = mass / np.maximum(mass.sum(axis=1, keepdims=True), _TINY)
    safe_mass = np.maximum(mass, _TINY)[:, :, None]
    means = moments[:, :, 1 : 1 + dim] / safe_mass
    second = moments[:, :, 1 + dim :].reshape(mass.shape + (dim, dim)) / safe_mass[..., None]
    covariances = second - means[:, :, :, None] * means[:, :, None, :]
    covariances = 0.5 * (covariances + np.swapaxes(covariances, 2, 3))
    if block_mask is not None:
        covariances = covariances * block_mask
    covariances[..., np.arange(dim), np.arange(dim)] += epsilon
    return priors, means, covariances


def _log_weighted_densities_quadratic(
    features: np.ndarray, priors: np.ndarray, means: np.ndarray, cholesky: np.ndarray
) -> np.ndarray:
    """As :func:`_log_weighted_densities`, from features φ (B, N, 1 + D + D²) → (B, N, K)."""
    dim = means.shape[-1]
    inverse = np.linalg.inv(cholesky)  # L⁻¹, lower triangular; D is small
    precision = np.swapaxes(inverse, 2, 3) @ inverse  # P = L⁻ᵀ L⁻¹
    p_mu = np.einsum("bkij,bkj->bki", precision, means)
    coefficients = np.concatenate(
        [np.sum(means * p_mu, axis=-1)[..., None], -2.0 * p_mu, precision.reshape(precision.shape[:2] + (dim * dim,))],
        axis=2,
    )  # (B, K, 1 + D + D²)
    mahalanobis = np.maximum(features @ np.swapaxes(coefficients, 1, 2), 0.0)  # (B, N, K)
    log_det = 2.0 * np.sum(np.log(np.diagonal(cholesky, axis1=2, axis2=3)), axis=-1)  # (B, K)
    with np.errstate(divide="ignore"):
        log_priors = np.log(priors)
    return (log_priors - 0.5 * (dim * LOG_2PI + log_det))[:, None, :] - 0.5 * mahalanobis


def _cholesky(covariances: np.ndarray, fits: np.ndarray | None = None) -> np.ndarray:
    try:
        return np.linalg.cholesky(covariances)
    except np.linalg.LinAlgError:
        eigenvalues = np.linalg.eigvalsh(0.5 * (covariances + np.swapaxes(covariances, -1, -2)))
        fit, component = (int(i) for i in np.argwhere(eigenvalues.min(axis=-1) <= 0)[0])
        fit = int(fits[fit]) if fits is not None else fit
        raise GMMError(
            f"regularization: covariance {component} of fit {fit} is singular (smallest eigenvalue "
            f"{eigenvalues.min():.3g}); use a larger positive regularization"
        ) from None


def _log_weighted_densities(
    samples: np.ndarray, priors: np.ndarray, means: np.ndarray, cholesky: np.ndarray
) -> np.ndarray:
    """``log π_k + log N(ξ_n | μ_k, L_k L_kᵀ)`` for samples (B, N, D) → (B, N, K)."""
    dim = samples.shape[-1]
    inverse = np.linalg.inv(cholesky)  # (B, K, D, D), lower triangular; D is small
    centred = samples[:, None, :, :] - means[:, :, None, :]  # (B, K, N, D)
    whitened = centred @ np.swapaxes(inverse, 2, 3)  # rows L⁻¹(ξ − μ)
    mahalanobis = np.sum(whitened**2, axis=-1)  # (B, K, N)
    log_det = 2.0 * np.sum(np.log(np.diagonal(cholesky, axis1=2, axis2=3)), axis=-1)  # (B, K)
    with np.errstate(divide="ignore"):
        log_priors = np.log(priors)
    log_weighted = log_priors[:, :, None] - 0.5 * (dim * LOG_2PI + log_det[:, :, None] + mahalanobis)
    return np.swapaxes(log_weighted, 1, 2)


def _logsumexp(values: np.ndarray, axis: int) -> np.ndarray:
    peak = np.max(values, axis=axis, keepdims=True)
    peak = np.where(np.isfinite(peak), peak, 0.0)
    with np.errstate(divide="ignore"):
        return np.squeeze(peak, axis=axis) + np.log(np.sum(np.exp(values - peak), axis=axis))
