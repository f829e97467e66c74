"""Bootstrap particle filter for a moving target from ranges (``TrackingConfig.estimator="pf"``).

Model, per (env, target), in world units (km, steps): the state ``[x, y, vx, vy, scale]`` is
nearly constant velocity, ``s' = F s + G w`` with ``G = [I/2, I]`` and a white acceleration
``w ~ N(0, a^2 I)``, ``a = filter_accel_mps2 * dt^2 / 1000`` km per step^2, and a constant range
scale error: a range is ``z = (1 + scale) |p - o| + noise`` (the EKF's model; the world's ranges
carry a +1% sound-speed error, 1.1 m on a 110 m circle, which a filter without the scale absorbs
into a confidently wrong velocity: without it the median steady-state error on the static task
was 12 m instead of 0.33 m).
Each (env, target) holds ``pf_particles`` particles and their normalised weights:

- start: at the first valid range ``z`` from observer ``o``, particles on the annulus
  ``(1 + scale) |p - o| = z + N(0, r^2)`` at uniform bearings, velocities ``N(0, filter_speed_std^2)``
  per axis, scales ``N(0, SCALE_PRIOR_STD^2)``; the other trackers' ranges of that step weigh them;
- step: predict every particle, multiply its weight by the likelihood of every tracker's range
  (the fused update), then the weighted mean and covariance; when the effective sample size drops
  below ``pf_resample_threshold * P``, systematic resampling, then a roughening jitter ``h L e``
  with ``L L^T`` the weighted 5x5 covariance, ``e ~ N(0, I)`` and ``h = ROUGHENING * P^(-1/4)``
  (about the spacing of P points in 4 to 5 dimensions, after Gordon et al. 1993), so copies
  separate without process noise (the static default has almost none) and correlated beliefs
  stay thin;
- collapse: when no particle lies within ``COLLAPSE_SIGMAS`` range stds of some new range's
  circle, or the weights underflow, the cloud has lost the target (a turn the nearly constant
  velocity model cannot follow): it restarts on the annulus of the new range, on the arc of
  ``RESTART_ARC_KM`` either side of the last estimate if the cloud was localised (the whole
  annulus otherwise), and ``degenerate`` is raised for that step.

Likelihood: range n weighs with std ``s_n = max(r, LIKELIHOOD_SPREAD * std_n)``, where
``r = filter_range_std_km`` and ``std_n`` is the weighted std of the particles' predicted range
residuals. While the cloud is much wider than r (the start, a restart) a likelihood of std r
keeps about ``r / std_n`` of the particles, and the cloud shrinks onto a few copies whose spread
no longer says where the target may be; the widened likelihood keeps a fixed share of them
(about ``sqrt(2) * LIKELIHOOD_SPREAD``) at the cost of part of that range's information. Once
the cloud is as narrow as the ranges allow, ``s_n = r``: the plain bootstrap filter. The Gaussian
``exp(-t)`` is evaluated as ``(1 - t / 1024)^1024`` (relative error below ``t^2 / 2048``): ten
multiplications that vectorise, where ``exp`` does not.

``has_estimate``: the cloud counts as localised once it rests on ``MIN_POINTS`` ranges and its
position spread ``sqrt(trace cov)`` is at most ``LOCALISED_SPREAD_KM`` and at most
``LOCALISED_ANGLE`` times the distance from its mean to the nearest tracker (a ring or two mirror
images round a tracker are wide as seen from it, however small: their mean would sit on the
tracker). From then on ``position`` and ``velocity`` are the weighted means. Before the first
localised cloud ``position`` is tracker 0's position (as for the LS); after a collapse the
previous estimate is held until the restarted cloud is localised again, by the spread bound
alone (the restart arc near the old estimate already excludes the mirror image; with the angle
bound too, medium lost 12.5% of its targets at step 200 instead of 9.0%, mostly to turns in the
last 25 steps whose restarted cloud was not yet re-localised). ``num_points`` counts the
ranges since the cloud (re)started.

Numbers: particles and weights are float32 (twice the SIMD width of float64, half the memory
traffic), positions relative to a float64 ``anchor`` per (env, target) that moves to the weighted
mean at every resampling, so they stay small and float32 resolves them to far below a millimetre.
Randomness: each (env, target) has a SplitMix64 counter, seeded at ``reset_rows`` from one draw of
the row's generator. Normal and uniform deviates are read from fixed pools (``POOL_BITS``
shuffled quantiles) at random offsets drawn from that counter, one offset per step and use, so
a whole particle set's noise is a contiguous, vectorised read (P distinct pool entries per use
while P <= the pool). Rows are independent, so the parallel kernel gives the same bits for any
number of threads.
"""

from __future__ import annotations

import math

import numpy as np
from numba import get_num_threads, njit, prange
from scipy.special import ndtri

from rostrack_mpe.estimators.base import Estimator
from rostrack_mpe.estimators.ekf import SCALE_PRIOR_STD  # the range scale error's prior, as the EKF's
from rostrack_mpe.estimators.ls import MIN_POINTS  # ranges before the cloud may count as localised

LOCALISED_SPREAD_KM = 0.1  # position spread sqrt(trace cov) up to which the cloud is an estimate ...
LOCALISED_ANGLE = 0.25  # ... and up to this times the distance from its mean to the nearest tracker
LIKELIHOOD_SPREAD = 0.5  # likelihood std at least this times the predicted residuals' std
ROUGHENING = 1.0  # roughening bandwidth h = ROUGHENING * P^(-1/4) (times the cloud's covariance)
COLLAPSE_SIGMAS = 5.0  # no particle within this many range stds of a range's circle: the track is lost
RESTART_ARC_KM = 0.1  # a lost localised cloud restarts on the arc this long either side of its estimate
POOL_BITS = 16

# No nnan/ninf: the checks must stay. No nsz: with it, the kernel compiled in the process and the
# same kernel loaded from numba's cache gave different bits (measured on 120 steps x 16 envs), so a
# result depended on whether the cache was warm; without it both agree and the speed is unchanged.
_FASTMATH = {"arcp", "contract", "afn", "reassoc"}
_STATE = 5  # x, y, vx, vy, scale
_MOMENTS = 8  # means of x, y, vx, vy; covariance xx, xy, yy; effective sample size
_SCRATCH_ROWS = 2 * _STATE + 2  # noise, resampled copies, likelihood exponents, squared residuals
_F32 = np.float32
_KERNEL_POWER_LOG2 = 10  # the likelihood kernel (1 - t / 2^10)^(2^10)
# Subnormal float32 numbers cost a hundred cycles an operation: the likelihood exponent is capped at
# _MAX_EXPONENT (exp(-40) is no weight beside the best particle's 1, and (1 - 40 / 1024)^k stays
# normal for every k) and normalised weights below _MIN_WEIGHT become 0, so no product is subnormal.
_MAX_EXPONENT = 40.0
_MIN_WEIGHT = 1e-15
_MIN_WEIGHT_SUM = 1e-30  # a smaller sum of the updated weights is a collapse (and 1 / sum stays finite)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1, _MIX2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
_S11, _S27, _S30, _S31 = (np.uint64(s) for s in (11, 27, 30, 31))
_POOL_SHIFT = np.uint64(64 - POOL_BITS)


def _pool(quantiles: np.ndarray, seed: int) -> np.ndarray:
    """The quantiles in a fixed shuffled order, float32."""
    return np.random.default_rng(seed).permutation(quantiles).astype(np.float32)


_POOL_SIZE = 1 << POOL_BITS
_MIDPOINTS = (np.arange(_POOL_SIZE) + 0.5) / _POOL_SIZE
_NORMAL_QUANTILES = ndtri(_MIDPOINTS)
NORMAL_POOL = _pool(_NORMAL_QUANTILES / np.sqrt(np.mean(_NORMAL_QUANTILES**2)), 1)  # unit variance
UNIFORM_POOL = _pool(2.0 * _MIDPOINTS - 1.0, 2)  # U(-1, 1)


class ParticleFilter(Estimator):
    """Bootstrap particle filter per (env, target), fusing every tracker's range each step."""

    name = "pf"
    has_velocity = True

    def __init__(self, config, num_envs: int):
        super().__init__(config, num_envs)
        shape = (num_envs, config.num_targets)
        count = config.pf_particles
        # Structure of arrays [x, y, vx, vy, scale] x P per (env, target): the particle loops vectorise.
        self.particles = np.zeros(shape + (_STATE, count), dtype=np.float32)
        self.weights = np.full(shape + (count,), 1.0 / count, dtype=np.float32)
        self.anchor = np.zeros(shape + (2,))
        self.rng = np.zeros(shape, dtype=np.uint64)
        self.initialised = np.zeros(shape, dtype=bool)
        self.localised = np.zeros(shape, dtype=bool)
        self.points = np.zeros(shape, dtype=np.int64)
        self.cov = np.zeros(shape + (2, 2))
        # Everything the kernel takes besides a step's inputs, built once (a step's Python overhead
        # is then one call): the live arrays and the parameters in world units.
        range_std = config.filter_range_std_km
        accel = config.filter_accel_mps2 * config.dt_s**2 / 1000.0  # km per step^2
        speed_std = config.filter_speed_std_mps * config.dt_s / 1000.0  # km per step
        self._kernel_args = (
            self.particles, self.weights, self.anchor, self.rng, self.initialised, self.localised, self.points,
            self.position, self.velocity, self.cov, self.has_estimate, self.degenerate, NORMAL_POOL, UNIFORM_POOL,
            _F32(accel), _F32(speed_std), _F32(SCALE_PRIOR_STD), range_std, LIKELIHOOD_SPREAD, ROUGHENING * count**-0.25,
            config.pf_resample_threshold * count, LOCALISED_SPREAD_KM, LOCALISED_ANGLE, MIN_POINTS,
            COLLAPSE_SIGMAS * range_std, RESTART_ARC_KM, 4 * get_num_threads(),
        )  # fmt: skip

    def reset_rows(self, rows, origin, rngs) -> None:
        seeds = np.array([rng.integers(0, 2**63) for rng in rngs], dtype=np.uint64)
        pf_reset(
            np.asarray(rows, dtype=np.int64), seeds, origin, self.rng, self.initialised, self.localised, self.points,
            self.cov, self.anchor, self.position, self.velocity, self.has_estimate, self.degenerate,
        )  # fmt: skip

    def update(self, rows, observers, ranges) -> None:
        pf_update(np.asarray(rows, dtype=np.int64), observers, ranges, *self._kernel_args)

    def covariance(self) -> np.ndarray:
        return self.cov.copy()

    def num_points(self) -> np.ndarray:
        return self.points.copy()

    def display_samples(self, row: int, count: int) -> np.ndarray:
        """Every (P / count)-th particle's position per target [M, K, 2] km (the cloud's shape)."""
        step = max(1, -(-self.config.pf_particles // count))
        positions = self.particles[row, :, :2, ::step].transpose(0, 2, 1)
        return positions + self.anchor[row, :, None, :]


# --------------------------------------------------------------------------- reset and random numbers
@njit(cache=True)
def pf_reset(
    rows, seeds, origin, rng, initialised, localised, points, cov, anchor, position, velocity, has_estimate,
    degenerate,
):  # fmt: skip
    """Forget the rows: no cloud, the estimate at ``origin[i]`` (tracker 0's start), and each
    target's generator from ``seeds[i]`` (SplitMix64 outputs)."""
    for i in range(rows.shape[0]):
        b = rows[i]
        state = seeds[i]
        for m in range(rng.shape[1]):
            state += _GOLDEN
            rng[b, m] = _mix(state)
            initialised[b, m] = localised[b, m] = has_estimate[b, m] = degenerate[b, m] = False
            points[b, m] = 0
            cov[b, m] = 0.0
            anchor[b, m] = position[b, m] = origin[i]
            velocity[b, m] = 0.0


@njit(cache=True)
def _mix(x):
    """SplitMix64's output function of the counter value x."""
    x = (x ^ (x >> _S30)) * _MIX1
    x = (x ^ (x >> _S27)) * _MIX2
    return x ^ (x >> _S31)


@njit(cache=True)
def _uniform(state):
    """One uniform in [0, 1) and the advanced counter."""
    state += _GOLDEN
    return np.float64(_mix(state) >> _S11) * (1.0 / 9007199254740992.0), state


@njit(cache=True)
def _draw_pool(pool, scratch, state):
    """``scratch.shape[0]`` consecutive entries of ``pool`` from a random offset, and the advanced
    counter: a view of the pool itself when it is long enough (no copy), else ``scratch`` filled
    with the pool repeated from the offset."""
    state += _GOLDEN
    bits = _mix(state)
    size, count = pool.shape[0], scratch.shape[0]
    if count <= size:
        start = np.intp((bits >> _S11) % np.uint64(size - count + 1))
        return pool[start : start + count], state
    start = np.intp(bits >> _POOL_SHIFT)
    done = 0
    while done < count:
        run = min(count - done, size - start)
        source, target = pool[start : start + run], scratch[done : done + run]
        for i in range(run):  # a loop over views: no negative-index checks, so it vectorises
            target[i] = source[i]
        done += run
        start = 0
    return scratch, state


# --------------------------------------------------------------------------- particle passes
@njit(cache=True, fastmath=_FASTMATH)
def _start_annulus(x, w, state, noise, normals, uniforms, z, radius_std, speed_std, scale_std, bearing, half_width):
    """Particles on the arc ``bearing +- half_width`` (rad) of the annulus ``(1 + scale) |p| = z``
    (radial std radius_std) around the anchor, velocities and scale errors from their priors,
    equal weights."""
    count = x.shape[1]
    radial, state = _draw_pool(normals, noise[0], state)
    speed_x, state = _draw_pool(normals, noise[1], state)
    speed_y, state = _draw_pool(normals, noise[2], state)
    scale_noise, state = _draw_pool(normals, noise[3], state)
    spread, state = _draw_pool(uniforms, noise[4], state)
    px, py, vx, vy, scale = x[0], x[1], x[2], x[3], x[4]
    cos_b, sin_b = _F32(math.cos(bearing)), _F32(math.sin(bearing))
    half = _F32(0.5 * half_width)
    weight = _F32(1.0 / count)
    for p in range(count):
        # cos and sin of the offset o = half_width * u from the bearing, from Taylor series of its
        # half angle h (|h| <= pi / 2, error below 1e-6): they vectorise where math.cos does not.
        h = half * spread[p]
        h2 = h * h
        sin_h = h * (_F32(1.0) + h2 * (_F32(-1 / 6) + h2 * (_F32(1 / 120) + h2 * (_F32(-1 / 5040) + h2 * (
            _F32(1 / 362880) + h2 * _F32(-1 / 39916800))))))  # fmt: skip
        cos_h = _F32(1.0) + h2 * (_F32(-1 / 2) + h2 * (_F32(1 / 24) + h2 * (_F32(-1 / 720) + h2 * (
            _F32(1 / 40320) + h2 * (_F32(-1 / 3628800) + h2 * _F32(1 / 479001600))))))  # fmt: skip
        sin_o = _F32(2.0) * sin_h * cos_h
        cos_o = _F32(1.0) - _F32(2.0) * sin_h * sin_h
        scale[p] = scale_std * scale_noise[p]
        radius = (z + radius_std * radial[p]) / (_F32(1.0) + scale[p])
        px[p] = radius * (cos_b * cos_o - sin_b * sin_o)
        py[p] = radius * (sin_b * cos_o + cos_b * sin_o)
        vx[p] = speed_std * speed_x[p]
        vy[p] = speed_std * speed_y[p]
        w[p] = weight
    return state


@njit(cache=True, fastmath=_FASTMATH)
def _predict(x, state, noise, normals, accel):
    """One constant-velocity step with white acceleration noise of std ``accel`` per axis."""
    ax, state = _draw_pool(normals, noise[0], state)
    ay, state = _draw_pool(normals, noise[1], state)
    px, py, vx, vy = x[0], x[1], x[2], x[3]
    half = _F32(0.5) * accel
    for p in range(px.shape[0]):
        px[p] += vx[p] + half * ax[p]
        py[p] += vy[p] + half * ay[p]
        vx[p] += accel * ax[p]
        vy[p] += accel * ay[p]
    return state


@njit(cache=True)
def _least(values):
    """min of a float32 array of values >= 0: their IEEE bit patterns order as integers, and an
    integer minimum vectorises where a float one does not."""
    ordered = values.view(np.int32)
    least = ordered[0]
    for p in range(ordered.shape[0]):
        least = min(least, ordered[p])
    cell = np.empty(1, dtype=np.int32)
    cell[0] = least
    return cell.view(np.float32)[0]


@njit(cache=True, fastmath=_FASTMATH)
def _exponents(x, w, t, sq, obs, first, count, range_var, spread_sq):
    """The likelihood exponents ``factor * (t[p] - t_min)`` of the ranges obs[first:count]: the sum
    over them of r^2 / (2 s^2), r = (1 + scale) |p - o| - z the particle's range residual and s the
    widened likelihood std of that range (module docstring). For one range t holds r^2 and
    ``factor`` = 1 / (2 s^2) (a pass fewer); else t holds the sum and ``factor`` = 1. Returns
    (t_min, factor, nearest), nearest the largest over ranges of the smallest |r| (km)."""
    px, py, scale = x[0], x[1], x[4]
    size = px.shape[0]
    if count <= first:
        for p in range(size):
            t[p] = 0.0
        return _F32(0.0), _F32(1.0), 0.0
    single = count - first == 1
    residuals = t if single else sq
    nearest = 0.0
    for j in range(first, count):
        ox, oy, z = obs[j, 0], obs[j, 1], obs[j, 2]
        mean = square = _F32(0.0)
        for p in range(size):
            dx = px[p] - ox
            dy = py[p] - oy
            r = (_F32(1.0) + scale[p]) * math.sqrt(dx * dx + dy * dy) - z
            residuals[p] = r * r
            mean += w[p] * r
            square += w[p] * r * r
        var = max(np.float64(square) - np.float64(mean) ** 2, 0.0)
        inv_two_var = _F32(0.5 / max(range_var, spread_sq * var))
        least = _least(residuals)
        nearest = max(nearest, math.sqrt(least))
        if single:
            return least, inv_two_var, nearest
        if j == first:
            for p in range(size):
                t[p] = sq[p] * inv_two_var
        else:
            for p in range(size):
                t[p] += sq[p] * inv_two_var
    return _least(t), _F32(1.0), nearest


@njit(cache=True, fastmath=_FASTMATH)
def _likelihood(t):
    """exp(-t) for t >= 0 as (1 - t / 1024)^1024, with t capped at ``_MAX_EXPONENT``."""
    v = _F32(1.0) - min(t, _F32(_MAX_EXPONENT)) * _F32(1.0 / (1 << _KERNEL_POWER_LOG2))
    for _ in range(_KERNEL_POWER_LOG2):
        v = v * v
    return v


@njit(cache=True, fastmath=_FASTMATH)
def _weigh_and_moments(x, w, t, t_min, factor, weigh, moments):
    """Multiply w by exp(-factor (t - t_min)) (when ``weigh``), normalise, and write the weighted
    moments.

    ``moments`` = [mean x, y, vx, vy (positions relative to the anchor), var x, cov xy, var y,
    ESS]; returns the weight sum before normalising, or 0 when it is below ``_MIN_WEIGHT_SUM``
    (the weights have collapsed).
    """
    px, py, vx, vy = x[0], x[1], x[2], x[3]
    count = px.shape[0]
    r0, r1 = px[0], py[0]  # a shift inside the cloud keeps the sums exact
    zero = _F32(0.0)
    s = m0 = m1 = m2 = m3 = c00 = c10 = c11 = zero
    for p in range(count):
        wp = w[p] * _likelihood((t[p] - t_min) * factor) if weigh else w[p]
        w[p] = wp
        d0 = px[p] - r0
        d1 = py[p] - r1
        s += wp
        m0 += wp * d0
        m1 += wp * d1
        m2 += wp * vx[p]
        m3 += wp * vy[p]
        c00 += wp * d0 * d0
        c10 += wp * d1 * d0
        c11 += wp * d1 * d1
    if not s > _F32(_MIN_WEIGHT_SUM):
        return 0.0
    inv = _F32(1.0) / s
    squares = zero
    for p in range(count):
        wp = w[p] * inv
        wp = wp if wp >= _F32(_MIN_WEIGHT) else zero
        w[p] = wp
        squares += wp * wp
    total = np.float64(s)
    mx, my = m0 / total, m1 / total
    moments[0] = r0 + mx
    moments[1] = r1 + my
    moments[2] = m2 / total
    moments[3] = m3 / total
    moments[4] = max(c00 / total - mx * mx, 0.0)
    moments[5] = c10 / total - mx * my
    moments[6] = max(c11 / total - my * my, 0.0)
    moments[7] = 1.0 / np.float64(squares)  # the normalised weights' squares sum to at least 1/P
    return total


@njit(cache=True, fastmath=_FASTMATH)
def _roughening_factor(x, w, scale):
    """``scale`` times the lower Cholesky factor of the weighted covariance of all five state
    components, a float32 5x5 matrix; a direction without variance gets a zero column."""
    px, py, vx, vy, sc = x[0], x[1], x[2], x[3], x[4]
    r0, r1, r2, r3, r4 = px[0], py[0], vx[0], vy[0], sc[0]
    zero = _F32(0.0)
    m0 = m1 = m2 = m3 = m4 = zero
    c00 = c10 = c11 = c20 = c21 = c22 = c30 = c31 = c32 = c33 = c40 = c41 = c42 = c43 = c44 = zero
    for p in range(px.shape[0]):
        wp = w[p]
        d0 = px[p] - r0
        d1 = py[p] - r1
        d2 = vx[p] - r2
        d3 = vy[p] - r3
        d4 = sc[p] - r4
        m0 += wp * d0
        m1 += wp * d1
        m2 += wp * d2
        m3 += wp * d3
        m4 += wp * d4
        c00 += wp * d0 * d0
        c10 += wp * d1 * d0
        c11 += wp * d1 * d1
        c20 += wp * d2 * d0
        c21 += wp * d2 * d1
        c22 += wp * d2 * d2
        c30 += wp * d3 * d0
        c31 += wp * d3 * d1
        c32 += wp * d3 * d2
        c33 += wp * d3 * d3
        c40 += wp * d4 * d0
        c41 += wp * d4 * d1
        c42 += wp * d4 * d2
        c43 += wp * d4 * d3
        c44 += wp * d4 * d4
    mean = (m0, m1, m2, m3, m4)
    second = (c00, c10, c11, c20, c21, c22, c30, c31, c32, c33, c40, c41, c42, c43, c44)
    low = np.zeros((_STATE, _STATE))
    k = 0
    for i in range(_STATE):
        for j in range(i + 1):
            low[i, j] = np.float64(second[k]) - np.float64(mean[i]) * np.float64(mean[j])
            k += 1
    for j in range(_STATE):
        pivot = low[j, j]
        for k in range(j):
            pivot -= low[j, k] ** 2
        low[j, j] = math.sqrt(pivot) if pivot > 1e-30 else 0.0
        for i in range(j + 1, _STATE):
            value = low[i, j]
            for k in range(j):
                value -= low[i, k] * low[j, k]
            low[i, j] = value / low[j, j] if low[j, j] > 0.0 else 0.0
    return (low * scale).astype(np.float32)


@njit(cache=True)
def _mark_systematic(w, marks, u):
    """Systematic resampling's marks: output j takes the particle whose slice of the cumulative
    weights holds the point (j + u) / P. Each particle marks the first output it owns,
    ceil(P c - u) with c the weight before it (a later one with no output marks the same place and
    overwrites it), so the owner of output j is the largest mark up to j: no branch on the weights
    in the loops."""
    count = w.shape[0]
    for j in range(count):
        marks[j] = 0
    # In fixed point (P times the weights, 32 fraction bits) the running sum is an integer add, one
    # cycle per particle; ceil(P c - u) = (C - U + 2^32 - 1) >> 32.
    unit = float(1 << 32)
    cumulative = (1 << 32) - 1 - np.int64(u * unit)
    scale = count * unit
    for i in range(count):
        first = max(cumulative >> 32, 0)
        if first < count:
            marks[first] = i
        cumulative += np.int64(w[i] * scale)


@njit(cache=True, fastmath=_FASTMATH)
def _resample(x, w, state, noise, spare, marks, normals, moments, bandwidth):
    """Systematic resampling around the weighted mean (the new anchor), then the roughening jitter
    ``h L e`` (module docstring); equal weights afterwards. Returns the advanced counter."""
    count = x.shape[1]
    low = _roughening_factor(x, w, bandwidth)
    u, state = _uniform(state)
    _mark_systematic(w, marks, u)
    s0, s1, s2, s3, s4 = x[0], x[1], x[2], x[3], x[4]
    o0, o1, o2, o3, o4 = spare[0], spare[1], spare[2], spare[3], spare[4]
    i = 0
    for j in range(count):
        i = max(i, marks[j])
        o0[j] = s0[i]
        o1[j] = s1[i]
        o2[j] = s2[i]
        o3[j] = s3[i]
        o4[j] = s4[i]
    e0, state = _draw_pool(normals, noise[0], state)
    e1, state = _draw_pool(normals, noise[1], state)
    e2, state = _draw_pool(normals, noise[2], state)
    e3, state = _draw_pool(normals, noise[3], state)
    e4, state = _draw_pool(normals, noise[4], state)
    l00, l10, l11, l20, l21, l22 = low[0, 0], low[1, 0], low[1, 1], low[2, 0], low[2, 1], low[2, 2]
    l30, l31, l32, l33 = low[3, 0], low[3, 1], low[3, 2], low[3, 3]
    l40, l41, l42, l43, l44 = low[4, 0], low[4, 1], low[4, 2], low[4, 3], low[4, 4]
    shift0, shift1 = _F32(moments[0]), _F32(moments[1])
    weight = _F32(1.0 / count)
    for j in range(count):
        s0[j] = o0[j] - shift0 + l00 * e0[j]
        s1[j] = o1[j] - shift1 + l10 * e0[j] + l11 * e1[j]
        s2[j] = o2[j] + l20 * e0[j] + l21 * e1[j] + l22 * e2[j]
        s3[j] = o3[j] + l30 * e0[j] + l31 * e1[j] + l32 * e2[j] + l33 * e3[j]
        s4[j] = o4[j] + l40 * e0[j] + l41 * e1[j] + l42 * e2[j] + l43 * e3[j] + l44 * e4[j]
        w[j] = weight
    return state


@njit(cache=True)
def _is_localised(observers, anchor, moments, max_spread, max_angle):
    """Whether the cloud is one small blob (module docstring, ``has_estimate``)."""
    spread = math.sqrt(moments[4] + moments[6])
    nearest = math.inf
    for n in range(observers.shape[0]):
        dx = anchor[0] + moments[0] - observers[n, 0]
        dy = anchor[1] + moments[1] - observers[n, 1]
        nearest = min(nearest, math.sqrt(dx * dx + dy * dy))
    return spread <= max_spread and spread <= max_angle * nearest


# --------------------------------------------------------------------------- the update
@njit(cache=True, parallel=True)
def pf_update(
    rows, observers, ranges, particles, weights, anchor, rng, initialised, localised, points, position,
    velocity, cov, has_estimate, degenerate, normals, uniforms, accel, speed_std, scale_std, range_std,
    likelihood_spread, bandwidth, resample_ess, localised_spread, localised_angle, min_points, collapse_km,
    restart_arc_km, max_chunks,
):  # fmt: skip
    """Predict and update every target of the given rows, split into at most ``max_chunks`` chunks
    of rows with one scratch each (a row's result never depends on the chunking)."""
    num_rows, num_trackers, num_targets = rows.shape[0], ranges.shape[1], ranges.shape[2]
    count = particles.shape[3]
    chunks = min(num_rows, max_chunks)
    range_var = range_std * range_std
    spread_sq = likelihood_spread * likelihood_spread
    for c in prange(chunks):
        scratch = np.empty((_SCRATCH_ROWS, count), dtype=np.float32)
        noise, spare, t, sq = scratch[:_STATE], scratch[_STATE : 2 * _STATE], scratch[-2], scratch[-1]
        marks = np.empty(count, dtype=np.int64)
        obs = np.empty((num_trackers, 3), dtype=np.float32)
        moments = np.zeros(_MOMENTS)
        for i in range(c * num_rows // chunks, (c + 1) * num_rows // chunks):
            b = rows[i]
            for m in range(num_targets):
                x, w, state = particles[b, m], weights[b, m], rng[b, m]
                degenerate[b, m] = False
                k = 0
                for n in range(num_trackers):
                    if ranges[b, n, m] >= 0.0:
                        if k == 0 and not initialised[b, m]:  # a new cloud is anchored at its first observer
                            anchor[b, m, 0] = observers[b, n, 0]
                            anchor[b, m, 1] = observers[b, n, 1]
                        obs[k, 0] = observers[b, n, 0] - anchor[b, m, 0]
                        obs[k, 1] = observers[b, n, 1] - anchor[b, m, 1]
                        obs[k, 2] = ranges[b, n, m]
                        k += 1
                if k == 0 and not initialised[b, m]:
                    position[b, m, 0] = observers[b, 0, 0]
                    position[b, m, 1] = observers[b, 0, 1]
                    continue
                restart = not initialised[b, m]
                bearing, half_width = 0.0, math.pi
                if not restart:
                    state = _predict(x, state, noise, normals, accel)
                    t_min, factor, nearest = _exponents(x, w, t, sq, obs, 0, k, range_var, spread_sq)
                    if nearest > collapse_km or _weigh_and_moments(x, w, t, t_min, factor, k > 0, moments) == 0.0:
                        restart = True
                        degenerate[b, m] = True
                        ox, oy = obs[0, 0], obs[0, 1]
                        if localised[b, m]:
                            # A track lost by a localised cloud restarts on the arc near its estimate.
                            bearing = math.atan2(
                                position[b, m, 1] - anchor[b, m, 1] - oy, position[b, m, 0] - anchor[b, m, 0] - ox
                            )
                            half_width = min(math.pi, restart_arc_km / max(np.float64(obs[0, 2]), 1e-9))
                        anchor[b, m, 0] += ox
                        anchor[b, m, 1] += oy
                        for j in range(k):
                            obs[j, 0] -= ox
                            obs[j, 1] -= oy
                    else:
                        points[b, m] += k
                if restart:
                    # (Re)start on the first range's annulus; the other trackers' ranges weigh it.
                    state = _start_annulus(
                        x, w, state, noise, normals, uniforms, obs[0, 2], _F32(range_std), speed_std, scale_std,
                        bearing, half_width,
                    )  # fmt: skip
                    t_min, factor, _ = _exponents(x, w, t, sq, obs, 1, k, range_var, spread_sq)
                    if _weigh_and_moments(x, w, t, t_min, factor, k > 1, moments) == 0.0:
                        for p in range(count):  # the other ranges contradict this one: the bare annulus
                            w[p] = _F32(1.0 / count)
                        _weigh_and_moments(x, w, t, t_min, factor, False, moments)
                    initialised[b, m] = True
                    localised[b, m] = False
                    points[b, m] = k
                cov[b, m, 0, 0] = moments[4]
                cov[b, m, 0, 1] = cov[b, m, 1, 0] = moments[5]
                cov[b, m, 1, 1] = moments[6]
                if not localised[b, m] and points[b, m] >= min_points:
                    # A cloud restarted after a collapse lies on an arc near the old estimate, which
                    # already excludes the mirror image: it needs the spread bound only.
                    angle = localised_angle if not has_estimate[b, m] else math.inf
                    localised[b, m] = _is_localised(observers[b], anchor[b, m], moments, localised_spread, angle)
                if localised[b, m]:
                    position[b, m, 0] = anchor[b, m, 0] + moments[0]
                    position[b, m, 1] = anchor[b, m, 1] + moments[1]
                    velocity[b, m, 0] = moments[2]
                    velocity[b, m, 1] = moments[3]
                    has_estimate[b, m] = True
                elif not has_estimate[b, m]:
                    # Before the first estimate, q_hat is tracker 0's position (as the LS's, III-E).
                    position[b, m, 0] = observers[b, 0, 0]
                    position[b, m, 1] = observers[b, 0, 1]
                if moments[7] < resample_ess:
                    state = _resample(x, w, state, noise, spare, marks, normals, moments, bandwidth)
                    anchor[b, m, 0] += moments[0]
                    anchor[b, m, 1] += moments[1]
                rng[b, m] = state
