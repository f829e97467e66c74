"""Compiled loops over the batch axis: the world's physics, observation and reward arithmetic.

Each kernel walks the env rows it is given (``rows`` or all of them) and updates the state arrays
of ``WorldState`` and the scenario in place (each estimator's arithmetic is in its own module
under ``rostrack_mpe/estimators/``, written the same way). Written as plain loops and
compiled with numba, the same code serves a PettingZoo env (B = 1, where numpy's per-call overhead
would dominate) and a vector env of thousands (where the loops run at C speed with no temporaries).

Equation references are to the paper (Masmitja et al.) and to the public-code account in
``docs/reference-code.md``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TWO_PI = 2.0 * math.pi
MISSING_RANGE = -1.0  # a range that was not measured (max range or dropout), as in the public code

MOTION_STATIC, MOTION_CONSTANT_VELOCITY, MOTION_RANDOM_HEADING, MOTION_LEVY, MOTION_PRESET = 0, 1, 2, 3, 4


# --------------------------------------------------------------------------- kinematics
@njit(cache=True)
def advance(
    rows, actions, slots, heading, tracker_pos, current, max_yaw, clip_actions, yaw_std, yaw_tape, step_len,
    motion, target_pos, target_step, target_speed, heading_tape, levy_tape,
    target_heading, turn_rate, turn_left, countdown, interval_tape, interval_first, interval_last, turn_steps,
):  # fmt: skip
    """One step of tracker kinematics (paper eq. 2) and target motion for the envs in ``rows``.

    ``actions`` [B, N] must be finite; they are clipped to [-1, 1] here unless ``clip_actions`` is
    False (``TrackingConfig.clip_actions``: the public env applies any action). A preset's target flies
    straight at its speed; when its countdown runs out it draws a new heading (``heading_tape``)
    and turns onto it at a constant rate over ``turn_steps`` steps, and draws the next countdown
    U{interval_first..interval_last} (``interval_tape``).
    """
    num_trackers = heading.shape[1]
    num_targets = target_pos.shape[1]
    for i in range(rows.shape[0]):
        b = rows[i]
        k = slots[b]
        for n in range(num_trackers):
            action = actions[b, n]
            if clip_actions:
                action = min(max(action, -1.0), 1.0)
            dpsi = max_yaw * action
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
            elif motion == MOTION_PRESET:
                if countdown[b, m] <= 0:
                    change = (heading_tape[b, k, m] - target_heading[b, m] + math.pi) % TWO_PI - math.pi
                    turn_rate[b, m] = change / turn_steps
                    turn_left[b, m] = turn_steps
                    span = interval_last - interval_first + 1
                    countdown[b, m] = interval_first + int(math.floor(interval_tape[b, k, m] * span))
                if turn_left[b, m] > 0:
                    target_heading[b, m] = (target_heading[b, m] + turn_rate[b, m]) % TWO_PI
                    turn_left[b, m] -= 1
                countdown[b, m] -= 1
                length = target_speed[b, m]
                target_pos[b, m, 0] += length * math.cos(target_heading[b, m])
                target_pos[b, m, 1] += length * math.sin(target_heading[b, m])
            else:
                length = target_speed[b, m]
                if motion == MOTION_LEVY:
                    length *= levy_tape[b, k, m]
                angle = heading_tape[b, k, m]
                target_pos[b, m, 0] += length * math.cos(angle)
                target_pos[b, m, 1] += length * math.sin(angle)


# --------------------------------------------------------------------------- reset
@njit(cache=True)
def start_episodes(
    rows, draws, starts, area_km, target_min_km, other_min_km, max_distance_km, depth_m, depth_span_m,
    current_per_step, speed_low, speed_span, dt_s, speed_factor, moving, preset, turn_first, turn_count,
    tracker_pos, heading, target_pos, depth_km, depth_sq, current, target_speed, target_step,
    target_heading, target_turn_rate, target_turn_left, target_countdown, in_range_origin, step_count,
):  # fmt: skip
    """A new episode's state for the envs in ``rows`` from their uniforms ``draws[i]``, whose ten
    quantities start at ``starts`` (``TrackingWorld.__init__`` lays them out; ``reset_rows`` says
    what each is: the paper's setup). Target speeds, km per step, are
    ``(speed_low + speed_span * u) * dt_s / 1000`` (a preset's range, m/s) or ``speed_factor * u``."""
    n, m = tracker_pos.shape[1], target_pos.shape[1]
    pos_at, heading_at, dist_at, bearing_at, depth_at = starts[0], starts[1], starts[2], starts[3], starts[4]
    speed_at = starts[5]
    direction_at, target_heading_at, target_speed_at, turn_at = starts[6], starts[7], starts[8], starts[9]
    target_low = min(target_min_km, max_distance_km)
    other_low = min(other_min_km, max_distance_km)
    for i in range(rows.shape[0]):
        b, u = rows[i], draws[i]
        x0 = (2.0 * u[pos_at] - 1.0) * area_km
        y0 = (2.0 * u[pos_at + 1] - 1.0) * area_km
        tracker_pos[b, 0, 0], tracker_pos[b, 0, 1] = x0, y0
        for j in range(m):
            distance = target_low + (max_distance_km - target_low) * u[dist_at + j]
            angle = TWO_PI * u[bearing_at + j]
            target_pos[b, j, 0] = x0 + math.cos(angle) * distance
            target_pos[b, j, 1] = y0 + math.sin(angle) * distance
        if n > 1:
            # Trackers 1..N-1 on bearings spread evenly from tracker 0's, as seen from target 0.
            base = math.atan2(y0 - target_pos[b, 0, 1], x0 - target_pos[b, 0, 0]) / TWO_PI
            for j in range(1, n):
                spread = (j + 0.5 * (u[pos_at + 2 * j + 1] - 0.5)) / n
                distance = other_low + (max_distance_km - other_low) * u[pos_at + 2 * j]
                angle = TWO_PI * (base + spread)
                tracker_pos[b, j, 0] = target_pos[b, 0, 0] + math.cos(angle) * distance
                tracker_pos[b, j, 1] = target_pos[b, 0, 1] + math.sin(angle) * distance
        for j in range(n):
            heading[b, j] = TWO_PI * u[heading_at + j]
            in_range_origin[b, j, 0] = tracker_pos[b, j, 0]
            in_range_origin[b, j, 1] = tracker_pos[b, j, 1]
        angle = TWO_PI * u[direction_at]
        current[b, 0] = math.cos(angle) * (current_per_step * u[speed_at])
        current[b, 1] = math.sin(angle) * (current_per_step * u[speed_at])
        for j in range(m):
            depth = (depth_m + depth_span_m * u[depth_at + j]) / 1000.0
            depth_km[b, j] = depth
            depth_sq[b, j] = depth * depth
            if preset:
                speed = (speed_low + speed_span * u[target_speed_at + j]) * dt_s / 1000.0
            else:
                speed = speed_factor * u[target_speed_at + j]
            target_speed[b, j] = speed
            angle = TWO_PI * u[target_heading_at + j]
            target_step[b, j, 0] = math.cos(angle) * speed if moving else 0.0
            target_step[b, j, 1] = math.sin(angle) * speed if moving else 0.0
            target_heading[b, j] = angle
            target_turn_rate[b, j] = 0.0
            target_turn_left[b, j] = 0
            target_countdown[b, j] = turn_first + np.int64(math.floor(u[turn_at + j] * turn_count)) if preset else 0
        step_count[b] = 0


# --------------------------------------------------------------------------- ranges
@njit(cache=True)
def measure(
    rows, slots, tracker_pos, target_pos, depth_sq, range_bias, noise_km, range_tape,
    max_range, dropout_p, dropout_tape, ranges,
):  # fmt: skip
    """Planar range from every tracker to every target (section III-D) into ``ranges`` [B, N, M].

    ``max_range`` <= 0 disables the range limit; a range that was not measured is MISSING_RANGE.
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
                ranges[b, n, m] = planar if valid else MISSING_RANGE


# --------------------------------------------------------------------------- observation
@njit(cache=True)
def observe(
    rows, reference_layout, tracker_pos, heading, speed, estimate, has_estimate, ranges, depth_km, origin,
    with_velocity, velocity, velocity_to_mps, spread, out,
):  # fmt: skip
    """Per-tracker observations (section III-F) of the envs ``rows`` into ``out`` [B, N, obs_dim].

    Paper layout: [p, v (m/s), p - q_hat_j, p_k - p (k != i), z_j]; p - q_hat is 0 without an
    estimate. Reference layout: [v (km/s), p, q_hat_j - p, p_k - p, z_j, depth_j, origin].
    ``with_velocity`` (a velocity-carrying estimator) appends, per target j, the estimated target
    velocity [vx_j, vy_j] in m/s and the estimate's spread sqrt(trace P_j) in km (0 without an
    estimate); ``velocity`` is in km per step, times ``velocity_to_mps`` gives m/s.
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
                j += 2
            if with_velocity:
                for m in range(num_targets):
                    known = has_estimate[b, m]
                    o[j] = velocity[b, m, 0] * velocity_to_mps if known else 0.0
                    o[j + 1] = velocity[b, m, 1] * velocity_to_mps if known else 0.0
                    o[j + 2] = spread[b, m] if known else 0.0
                    j += 3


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
def _terminal_tests(tracker_pos, estimate, has_estimate, b, max_distance, min_distance, collision_km):
    """Eq. 8's terminal tests of env ``b``: (far, near, collided): some tracker's nearest estimated
    target beyond ``max_distance``, some tracker's nearest estimated target closer than
    ``min_distance``, two trackers closer than ``collision_km``."""
    num_trackers, num_targets = tracker_pos.shape[1], estimate.shape[1]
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
    return far, near, num_trackers > 1 and _tracker_collided(tracker_pos, b, collision_km)


@njit(cache=True)
def terminal_tests(tracker_pos, estimate, has_estimate, max_distance, min_distance, collision_km, out):
    """``_terminal_tests`` of every env into ``out`` [B, 3] bool (far, near, collided)."""
    for b in range(out.shape[0]):
        out[b, 0], out[b, 1], out[b, 2] = _terminal_tests(
            tracker_pos, estimate, has_estimate, b, max_distance, min_distance, collision_km
        )


@njit(cache=True)
def _terminal_penalty(tracker_pos, estimate, has_estimate, b, max_distance, min_distance, collision_km,
                      far_penalty, near_penalty, collision_penalty):  # fmt: skip
    """r_terminal of env ``b`` (eq. 8) and whether the episode ends (``_terminal_tests``)."""
    far, near, collided = _terminal_tests(tracker_pos, estimate, has_estimate, b, max_distance, min_distance, collision_km)
    penalty = 0.0
    if far:
        penalty += far_penalty
    if near:
        penalty += near_penalty
    if collided:
        penalty += collision_penalty
    return penalty, far or near or collided


@njit(cache=True)
def paper_reward(
    rows, tracker_pos, estimate, has_estimate, error_km, lam, distance_th, error_th, max_distance, min_distance,
    collision_km, far_penalty, near_penalty, collision_penalty, reward, terminated,
):  # fmt: skip
    """r = r_d + r_e + r_terminal (eqs. 6-8), summed over targets and shared by the trackers.

    r_d uses the distance to the *estimated* target from the nearest tracker and is 0 until the
    first estimate; the terminal tests use each tracker's nearest estimated target.
    """
    num_targets = estimate.shape[1]
    for i in range(rows.shape[0]):
        b = rows[i]
        r = 0.0
        for m in range(num_targets):
            e = error_km[b, m]
            r += lam * (0.5 - e) if e > error_th else 1.0
            if has_estimate[b, m]:
                nearest = _nearest_tracker(tracker_pos, b, estimate[b, m, 0], estimate[b, m, 1])
                r += lam * (0.5 - nearest) if nearest > distance_th else 1.0
        penalty, done = _terminal_penalty(
            tracker_pos, estimate, has_estimate, b, max_distance, min_distance, collision_km,
            far_penalty, near_penalty, collision_penalty,
        )  # fmt: skip
        reward[b] = r - penalty
        terminated[b] = done


@njit(cache=True)
def log_error_reward(
    rows, tracker_pos, estimate, has_estimate, error_km, floor_km, max_distance, min_distance, collision_km,
    far_penalty, near_penalty, collision_penalty, reward, terminated,
):  # fmt: skip
    """r = mean_m log(d_max / clip(e_m, floor, d_max)) + r_terminal: pays for the tracking error
    itself (each halving of every target's error is worth log 2 per step, at any scale), with no
    term for the distance to a target; the terminal tests are the paper's (eq. 8). Every step's
    reward is >= 0, so ending an episode early never pays (with -log e alone, every step costs,
    and a learner found that flying beyond d_max, -100 once, beat tracking to the end)."""
    num_targets = estimate.shape[1]
    for i in range(rows.shape[0]):
        b = rows[i]
        r = 0.0
        for m in range(num_targets):
            r += math.log(max_distance / min(max(error_km[b, m], floor_km), max_distance))
        penalty, done = _terminal_penalty(
            tracker_pos, estimate, has_estimate, b, max_distance, min_distance, collision_km,
            far_penalty, near_penalty, collision_penalty,
        )  # fmt: skip
        reward[b] = r / num_targets - penalty
        terminated[b] = done


@njit(cache=True)
def reference_reward(
    rows, tracker_pos, target_pos, origin, error_km, lam, distance_th, error_th, error_offset, distance_offset,
    max_range, max_distance, min_distance, collision_km, far_penalty, out_of_range_penalty, near_penalty,
    collision_penalty, reward, terminated,
):  # fmt: skip
    """The public code's reward (reference section 1.11): true distances, per-tracker rewards summed.

    ``max_range`` <= 0 selects the Jan-2022 rule (-100 beyond ``max_distance``); otherwise the
    two-stage rule: -0.1 per step beyond max range, -100 once 2 max ranges from the last in-range
    position (``origin``, updated here).
    """
    num_trackers = tracker_pos.shape[1]
    num_targets = target_pos.shape[1]
    for i in range(rows.shape[0]):
        b = rows[i]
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
