"""Compiled loops over the batch axis: the only place the world's arithmetic is written.

Each kernel walks the env rows it is given (``rows`` or all of them) and updates the state arrays
of ``WorldState``, ``BatchedLeastSquares`` and the scenario in place. Written as plain loops and
compiled with numba, the same code serves a PettingZoo env (B = 1, where numpy's per-call overhead
would dominate) and a vector env of thousands (where the loops run at C speed with no temporaries).

Equation references are to the paper (Masmitja et al.) and to the public-code account in
``shared/paper/reference-code-behaviour.md``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TWO_PI = 2.0 * math.pi
MISSING_RANGE = -1.0  # a range that was not measured (max range or dropout), as in the public code

MOTION_STATIC, MOTION_CONSTANT_VELOCITY, MOTION_RANDOM_HEADING, MOTION_LEVY = 0, 1, 2, 3

# Running-sum slots of the LS normal equations (estimator.py explains the algebra).
_N, _X, _Y, _XX, _XY, _YY, _B, _XB, _YB = range(9)


# --------------------------------------------------------------------------- kinematics
@njit(cache=True)
def advance(
    actions, slots, heading, tracker_pos, current, max_yaw, yaw_std, yaw_tape, step_len,
    motion, target_pos, target_step, target_speed, heading_tape, levy_tape,
):  # fmt: skip
    """One step of tracker kinematics (paper eq. 2) and target motion for every env.

    ``actions`` [B, N] must be finite; they are clipped to [-1, 1] here.
    """
    num_envs, num_trackers = heading.shape
    num_targets = target_pos.shape[1]
    for b in range(num_envs):
        k = slots[b]
        for n in range(num_trackers):
            dpsi = max_yaw * min(max(actions[b, n], -1.0), 1.0)  # actions are clipped to [-1, 1]
            if yaw_std > 0.0:
                dpsi += yaw_std * yaw_tape[b, k, n]  # actuation noise w of eq. 2
            psi = (heading[b, n] + dpsi) % TWO_PI
            heading[b, n] = psi
            # The tracker moves with the new heading: p_{t+1} = p_t + v g(psi_{t+1}) dt.
            tracker_pos[b, n, 0] += step_len * math.cos(psi) + current[b, 0]
            tracker_pos[b, n, 1] += step_len * math.sin(psi) + current[b, 1]
        if motion == MOTION_STATIC:
            continue
        for m in range(num_targets):
            if motion == MOTION_CONSTANT_VELOCITY:
                target_pos[b, m, 0] += target_step[b, m, 0]
                target_pos[b, m, 1] += target_step[b, m, 1]
            else:
                length = target_speed[b, m]
                if motion == MOTION_LEVY:
                    length *= levy_tape[b, k, m]
                angle = heading_tape[b, k, m]
                target_pos[b, m, 0] += length * math.cos(angle)
                target_pos[b, m, 1] += length * math.sin(angle)


# --------------------------------------------------------------------------- ranges + LS
@njit(cache=True)
def measure(
    rows, slots, tracker_pos, target_pos, depth_sq, range_bias, noise_km, range_tape,
    max_range, dropout_p, dropout_tape, ranges,
    sums, origin, stored, total_points, last_observer, last_range, window,
    estimate, has_estimate, degenerate, min_isotropy, min_points, plausible_factor, plausible_margin,
):  # fmt: skip
    """Range from every tracker to every target (section III-D), then the LS update (III-E).

    ``max_range`` <= 0 disables the range limit; ``window`` <= 0 keeps every point.
    """
    num_trackers = tracker_pos.shape[1]
    num_targets = target_pos.shape[1]
    for i in range(rows.shape[0]):
        b = rows[i]
        k = slots[i]
        for n in range(num_trackers):
            px = tracker_pos[b, n, 0]
            py = tracker_pos[b, n, 1]
            for m in range(num_targets):
                dx = target_pos[b, m, 0] - px
                dy = target_pos[b, m, 1] - py
                d2 = depth_sq[b, m]
                # Slant range with the +1% sound-speed bias and noise, projected with the known depth.
                slant = math.sqrt(dx * dx + dy * dy + d2) * (1.0 + range_bias) + noise_km * range_tape[b, k, n, m]
                planar = math.sqrt(abs(slant * slant - d2))
                valid = True
                if max_range > 0.0 and planar > max_range:
                    valid = False
                if dropout_p > 0.0 and dropout_tape[b, k, n, m] < dropout_p:
                    valid = False
                if valid:
                    ranges[b, n, m] = planar
                    # Every tracker's range feeds the target's one estimator (cooperative LS).
                    _ls_add(b, m, px, py, planar, sums, origin, stored, total_points, last_observer, last_range, window)
                else:
                    ranges[b, n, m] = MISSING_RANGE
        for m in range(num_targets):
            _ls_solve(
                b, m, tracker_pos[b, 0, 0], tracker_pos[b, 0, 1], sums, origin, total_points, last_observer,
                last_range, window, estimate, has_estimate, degenerate, min_isotropy, min_points,
                plausible_factor, plausible_margin,
            )  # fmt: skip


@njit(cache=True)
def _row_terms_into(s, sign, x, y, z):
    b = x * x + y * y - z * z
    s[_N] += sign
    s[_X] += sign * x
    s[_Y] += sign * y
    s[_XX] += sign * x * x
    s[_XY] += sign * x * y
    s[_YY] += sign * y * y
    s[_B] += sign * b
    s[_XB] += sign * x * b
    s[_YB] += sign * y * b


@njit(cache=True)
def _ls_add(b, m, ox, oy, z, sums, origin, stored, total_points, last_observer, last_range, window):
    """Add one range to the running sums; slide the window; rebuild the sums once per lap."""
    x = ox - origin[b, m, 0]
    y = oy - origin[b, m, 1]
    s = sums[b, m]
    _row_terms_into(s, 1.0, x, y, z)
    total = total_points[b, m]
    if window > 0:
        slot = total % window
        if total >= window:
            _row_terms_into(s, -1.0, stored[b, m, slot, 0], stored[b, m, slot, 1], stored[b, m, slot, 2])
        stored[b, m, slot, 0] = x
        stored[b, m, slot, 1] = y
        stored[b, m, slot, 2] = z
    total += 1
    total_points[b, m] = total
    last_observer[b, m, 0] = ox
    last_observer[b, m, 1] = oy
    last_range[b, m] = z
    if window > 0 and total % window == 0:
        # A full lap of the ring: recompute the sums exactly so add/subtract rounding cannot drift.
        for j in range(9):
            s[j] = 0.0
        for w in range(window):
            _row_terms_into(s, 1.0, stored[b, m, w, 0], stored[b, m, w, 1], stored[b, m, w, 2])


@njit(cache=True)
def _ls_solve(
    b, m, fallback_x, fallback_y, sums, origin, total_points, last_observer, last_range, window,
    estimate, has_estimate, degenerate, min_isotropy, min_points, plausible_factor, plausible_margin,
):  # fmt: skip
    """Solve 2 Cov(p) q = Cov(p, b); keep the previous estimate when the geometry is degenerate."""
    total = total_points[b, m]
    points = total if window <= 0 else min(total, window)
    good = False
    if points >= min_points:
        s = sums[b, m]
        n = s[_N]
        mx, my, mb = s[_X] / n, s[_Y] / n, s[_B] / n
        cxx = s[_XX] / n - mx * mx
        cxy = s[_XY] / n - mx * my
        cyy = s[_YY] / n - my * my
        cxb = s[_XB] / n - mx * mb
        cyb = s[_YB] / n - my * mb
        det = cxx * cyy - cxy * cxy
        trace = cxx + cyy
        # 4 det / trace^2 is 1 for observers spread evenly in all directions, 0 for collinear ones.
        if trace > 0.0 and det > 0.0 and 4.0 * det / (trace * trace) >= min_isotropy:
            qx = 0.5 * (cyy * cxb - cxy * cyb) / det + origin[b, m, 0]
            qy = 0.5 * (cxx * cyb - cxy * cxb) / det + origin[b, m, 1]
            dx = qx - last_observer[b, m, 0]
            dy = qy - last_observer[b, m, 1]
            # The target lies at range z from the newest observer: a solution far beyond is wrong.
            if math.sqrt(dx * dx + dy * dy) <= plausible_factor * last_range[b, m] + plausible_margin:
                estimate[b, m, 0] = qx
                estimate[b, m, 1] = qy
                has_estimate[b, m] = True
                good = True
        degenerate[b, m] = not good
    else:
        degenerate[b, m] = False
    if not good and not has_estimate[b, m]:
        # Before the first estimate, q_hat is the tracker's own position (section III-E).
        estimate[b, m, 0] = fallback_x
        estimate[b, m, 1] = fallback_y


@njit(cache=True)
def ls_add_rows(
    rows, observer, ranges, valid, sums, origin, stored, total_points, last_observer, last_range, window,
):  # fmt: skip
    """Add one range per (row, target) where ``valid``; ``observer`` [R, 2], ``ranges`` [R, M]."""
    for i in range(rows.shape[0]):
        for m in range(ranges.shape[1]):
            if valid[i, m]:
                _ls_add(rows[i], m, observer[i, 0], observer[i, 1], ranges[i, m], sums, origin, stored,
                        total_points, last_observer, last_range, window)  # fmt: skip


@njit(cache=True)
def ls_solve_rows(
    rows, fallback, sums, origin, total_points, last_observer, last_range, window,
    estimate, has_estimate, degenerate, min_isotropy, min_points, plausible_factor, plausible_margin,
):  # fmt: skip
    """Solve every target of the given rows; ``fallback`` [R, 2] is used before any estimate."""
    for i in range(rows.shape[0]):
        for m in range(sums.shape[1]):
            _ls_solve(rows[i], m, fallback[i, 0], fallback[i, 1], sums, origin, total_points, last_observer,
                      last_range, window, estimate, has_estimate, degenerate, min_isotropy, min_points,
                      plausible_factor, plausible_margin)  # fmt: skip


# --------------------------------------------------------------------------- observation
@njit(cache=True)
def observe(
    rows, reference_layout, tracker_pos, heading, speed, estimate, has_estimate, ranges, depth_km, origin, out,
):  # fmt: skip
    """Per-tracker observations (section III-F) of the envs ``rows`` into ``out`` [B, N, obs_dim].

    Paper layout: [p, v (m/s), p - q_hat_j, p_k - p (k != i), z_j]; p - q_hat is 0 without an
    estimate. Reference layout: [v (km/s), p, q_hat_j - p, p_k - p, z_j, depth_j, origin].
    """
    num_trackers = heading.shape[1]
    num_targets = estimate.shape[1]
    for i in range(rows.shape[0]):
        b = rows[i]
        for n in range(num_trackers):
            px = tracker_pos[b, n, 0]
            py = tracker_pos[b, n, 1]
            vx = math.cos(heading[b, n]) * speed
            vy = math.sin(heading[b, n]) * speed
            o = out[b, n]
            if reference_layout:
                o[0] = vx / 1000.0
                o[1] = vy / 1000.0
                o[2] = px
                o[3] = py
                sign = -1.0
            else:
                o[0] = px
                o[1] = py
                o[2] = vx
                o[3] = vy
                sign = 1.0
            j = 4
            for m in range(num_targets):
                if has_estimate[b, m]:
                    o[j] = sign * (px - estimate[b, m, 0])
                    o[j + 1] = sign * (py - estimate[b, m, 1])
                else:
                    o[j] = 0.0
                    o[j + 1] = 0.0
                j += 2
            for k in range(num_trackers):
                if k != n:
                    o[j] = tracker_pos[b, k, 0] - px
                    o[j + 1] = tracker_pos[b, k, 1] - py
                    j += 2
            for m in range(num_targets):
                o[j] = ranges[b, n, m]
                j += 1
            if reference_layout:
                for m in range(num_targets):
                    o[j] = depth_km[b, m]
                    j += 1
                o[j] = origin[b, n, 0]
                o[j + 1] = origin[b, n, 1]


# --------------------------------------------------------------------------- reward
@njit(cache=True)
def estimate_errors(estimate, target_pos, error_km):
    """||q_hat - q|| per (env, target)."""
    for b in range(estimate.shape[0]):
        for m in range(estimate.shape[1]):
            dx = estimate[b, m, 0] - target_pos[b, m, 0]
            dy = estimate[b, m, 1] - target_pos[b, m, 1]
            error_km[b, m] = math.sqrt(dx * dx + dy * dy)


@njit(cache=True)
def _tracker_collided(tracker_pos, b, collision_km):
    num_trackers = tracker_pos.shape[1]
    for i in range(num_trackers):
        for k in range(i + 1, num_trackers):
            dx = tracker_pos[b, i, 0] - tracker_pos[b, k, 0]
            dy = tracker_pos[b, i, 1] - tracker_pos[b, k, 1]
            if math.sqrt(dx * dx + dy * dy) < collision_km:
                return True
    return False


@njit(cache=True)
def _nearest_tracker(tracker_pos, b, x, y):
    """Distance from the point (x, y) to the nearest tracker of env ``b``."""
    nearest = math.inf
    for n in range(tracker_pos.shape[1]):
        dx = tracker_pos[b, n, 0] - x
        dy = tracker_pos[b, n, 1] - y
        nearest = min(nearest, math.sqrt(dx * dx + dy * dy))
    return nearest


@njit(cache=True)
def paper_reward(
    tracker_pos, estimate, has_estimate, error_km, lam, distance_th, error_th, max_distance, min_distance,
    collision_km, far_penalty, near_penalty, collision_penalty, reward, terminated,
):  # fmt: skip
    """r = r_d + r_e + r_terminal (eqs. 6-8), summed over targets and shared by the trackers.

    r_d uses the distance to the *estimated* target from the nearest tracker and is 0 until the
    first estimate; the terminal tests use each tracker's nearest estimated target.
    """
    num_envs, num_trackers = tracker_pos.shape[0], tracker_pos.shape[1]
    num_targets = estimate.shape[1]
    for b in range(num_envs):
        r = 0.0
        for m in range(num_targets):
            e = error_km[b, m]
            r += lam * (0.5 - e) if e > error_th else 1.0
            if has_estimate[b, m]:
                nearest = _nearest_tracker(tracker_pos, b, estimate[b, m, 0], estimate[b, m, 1])
                r += lam * (0.5 - nearest) if nearest > distance_th else 1.0
        far = False
        near = False
        for n in range(num_trackers):
            nearest = math.inf
            for m in range(num_targets):
                if has_estimate[b, m]:
                    dx = tracker_pos[b, n, 0] - estimate[b, m, 0]
                    dy = tracker_pos[b, n, 1] - estimate[b, m, 1]
                    nearest = min(nearest, math.sqrt(dx * dx + dy * dy))
            if nearest < math.inf:
                far |= nearest > max_distance
                near |= nearest < min_distance
        collided = num_trackers > 1 and _tracker_collided(tracker_pos, b, collision_km)
        if far:
            r -= far_penalty
        if near:
            r -= near_penalty
        if collided:
            r -= collision_penalty
        reward[b] = r
        terminated[b] = far or near or collided


@njit(cache=True)
def reference_reward(
    tracker_pos, target_pos, origin, error_km, lam, distance_th, error_th, error_offset, distance_offset,
    max_range, max_distance, min_distance, collision_km, far_penalty, out_of_range_penalty, near_penalty,
    collision_penalty, reward, terminated,
):  # fmt: skip
    """The public code's reward (reference section 1.11): true distances, per-tracker rewards summed.

    ``max_range`` <= 0 selects the Jan-2022 rule (-100 beyond ``max_distance``); otherwise the
    two-stage rule: -0.1 per step beyond max range, -100 once 2 max ranges from the last in-range
    position (``origin``, updated here).
    """
    num_envs, num_trackers = tracker_pos.shape[0], tracker_pos.shape[1]
    num_targets = target_pos.shape[1]
    for b in range(num_envs):
        per_target = 0.0
        for m in range(num_targets):
            e = error_km[b, m]
            per_target += 1.0 if e < error_th else lam * (error_offset - e)
            nearest = _nearest_tracker(tracker_pos, b, target_pos[b, m, 0], target_pos[b, m, 1])
            per_target += 1.0 if nearest < distance_th else lam * (distance_offset - nearest)
        r = num_trackers * per_target
        done = False
        for n in range(num_trackers):
            d = math.inf
            for m in range(num_targets):
                dx = tracker_pos[b, n, 0] - target_pos[b, m, 0]
                dy = tracker_pos[b, n, 1] - target_pos[b, m, 1]
                d = min(d, math.sqrt(dx * dx + dy * dy))
            if max_range <= 0.0:
                if d > max_distance:
                    r -= far_penalty
                    done = True
            elif d > max_range:
                ox = tracker_pos[b, n, 0] - origin[b, n, 0]
                oy = tracker_pos[b, n, 1] - origin[b, n, 1]
                if math.sqrt(ox * ox + oy * oy) > 2.0 * max_range:
                    r -= far_penalty
                    done = True
                else:
                    r -= out_of_range_penalty
            else:
                origin[b, n, 0] = tracker_pos[b, n, 0]
                origin[b, n, 1] = tracker_pos[b, n, 1]
            if d < min_distance:
                r -= near_penalty
                done = True
        if num_trackers > 1 and _tracker_collided(tracker_pos, b, collision_km):
            r -= collision_penalty
            done = True
        reward[b] = r
        terminated[b] = done
