"""SimulatedSwarm: n quadrotors, their inner loops and sensors, stepped in lock-step.

Each vehicle holds one command mode (simulator/modes.py CommandMode) until it is replaced:
- thrust_rates:  ThrustRates -> PX4-like rate loop (simulator/rate_control.py);
- velocity:      VelocityYawRate (yaw-frame velocity) -> cascade (formation/cascade.py), or
                 with velocity_loop "authors" / "authors-784aa3c" the authors' own loop
                 (simulator/authors_loop.py: moments straight to the mixer, no rate loop),
                 and then thrust_rates go through their rate mode 5 too;
- failsafe hold: the cascade with v_world = (0, 0, -failsafe_descent_m_s), zero yaw rate:
                 levels, stops, descends; at ground contact the rotors go to minimum speed.
reset_hover() puts every vehicle in velocity mode with a zero command (hold).

advance(duration_s) steps the physics at physics_dt_s (RK4, simulator/physics.py); every
physics_dt_s * k = 1 / inner_loop_hz the inner loops run on noisy sensor readings and set
the rotor speed commands held until the next tick. Ground: z cannot go below 0; on contact z
is clamped and the velocity and body rates are zeroed. crashed() is sticky: a touchdown
faster than crash_speed_m_s, or a non-finite state (that vehicle is then parked where it was
at the previous tick with zero velocity; a crashed vehicle's rotors stay at minimum).

Vehicle contact: at every inner-loop tick, two vehicles whose centres are closer than
VehicleParams.contact_distance_m (two arm lengths) collide; each time a pair comes into
contact a Contact (time, pair, distance) is recorded (contacts()). The bodies are not
modelled as rigid: a collision is counted, the vehicles fly on (a ground crash stops them).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from formation.cascade import VelocityCascade
from formation.quaternion import (
    quat_from_euler,
    quat_multiply,
    quat_to_rotation,
    yaw_from_quaternion,
)
from formation.types import ThrustRates, VehicleState, VelocityYawRate
from formation.vehicle import GRAVITY_M_S2, VehicleParams
from simulator.authors_loop import AuthorsVelocityLoop, authors_rate_mode
from simulator.mixer import InverseMixer, hover_rotor_speed_rad_s, mixer_matrix
from simulator.modes import CommandMode, VelocityLoop
from simulator.physics import OMEGA, STATE_SIZE, QuadrotorPhysics
from simulator.rate_control import RateController
from simulator.sensors import (
    NOISE_SHAPES,
    draw_noise,
    rotate_quaternions_small,
    rotation_vector_to_quaternion,
)

_RATES, _VELOCITY, _FAILSAFE = (CommandMode.THRUST_RATES.value, CommandMode.VELOCITY.value,
                                CommandMode.FAILSAFE.value)
_MODE_DTYPE = f"U{max(len(mode.value) for mode in CommandMode)}"


@dataclass(frozen=True)
class Contact:
    """Two vehicles (indices a < b) were distance_m apart at time_s: a contact (closer than
    the contact distance), or a flight's closest approach (closest_approach())."""

    time_s: float
    a: int
    b: int
    distance_m: float


class SimulatedSwarm:
    def __init__(self, params: VehicleParams, n: int, *, physics_dt_s: float = 1e-3,
                 inner_loop_hz: float = 200.0, seed: int = 0, noise: bool = True,
                 crash_speed_m_s: float = 1.5, failsafe_descent_m_s: float = 0.4,
                 noise_shape: str = "gaussian",
                 velocity_loop: str = VelocityLoop.PROJECT) -> None:
        ratio = 1.0 / (inner_loop_hz * physics_dt_s)
        if n < 1 or physics_dt_s <= 0 or round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError("need n >= 1 and 1 / inner_loop_hz a multiple of physics_dt_s")
        if noise_shape not in NOISE_SHAPES:
            raise ValueError(f"noise_shape must be one of {NOISE_SHAPES}, got {noise_shape!r}")
        self.params, self.n, self.noise = params, n, noise
        self.velocity_loop = VelocityLoop(velocity_loop)
        """Which loop flies VELOCITY commands (the failsafe hold always uses the cascade;
        THRUST_RATES always the rate loop)."""
        self.noise_shape = noise_shape
        """'gaussian' (the params' noise values are standard deviations) or 'uniform' (full
        widths of uniform noise, as the authors' model)."""
        self.physics_dt_s, self.inner_loop_hz = physics_dt_s, inner_loop_hz
        self.crash_speed_m_s, self.failsafe_descent_m_s = crash_speed_m_s, failsafe_descent_m_s
        self._steps_per_tick = int(round(ratio))
        loop_rng, sensor_rng = (np.random.default_rng(s)
                                for s in np.random.SeedSequence(seed).spawn(2))
        self._loop_rng, self._sensor_rng = loop_rng, sensor_rng
        self._sigma = np.repeat([params.noise_gyro_rad_s, params.noise_velocity_m_s,
                                 params.noise_attitude_rad], 3) if noise else np.zeros(9)
        self._sensor_sigmas = np.repeat([params.noise_attitude_rad, params.noise_gyro_rad_s,
                                         params.noise_velocity_m_s, params.noise_accel_m_s2], 3)
        """sensed_states' draws per vehicle: attitude, gyro, velocity, accelerometer."""
        self._mixer_thrust_row = mixer_matrix(params)[0]
        self._physics = QuadrotorPhysics(params, n)
        self._rate = RateController(params, n, inner_loop_hz)
        self._cascade = VelocityCascade(params)
        self._authors = (AuthorsVelocityLoop(params, self.velocity_loop.helpers)
                         if self.velocity_loop is not VelocityLoop.PROJECT else None)
        self._mix = InverseMixer(params)
        self._state = self._physics.state
        self._saved = np.zeros((n, STATE_SIZE))
        self._mode = np.full(n, CommandMode.VELOCITY.value, dtype=_MODE_DTYPE)
        """(n,) CommandMode values, a string array: compared with _RATES and the others
        (plain strings) it is one vectorised comparison, not a Python call per vehicle."""
        self._thrust_sp = np.full(n, params.weight_n)
        self._rates_sp = np.zeros((n, 3))
        self._velocity_sp_yaw = np.zeros((n, 3))
        self._yaw_rate_sp = np.zeros(n)
        self._crashed = np.zeros(n, bool)
        self._on_ground = np.zeros(n, bool)
        self._pairs = np.triu_indices(n, 1)
        self._touching = np.zeros(len(self._pairs[0]), bool)
        self._contacts: list[Contact] = []
        self._closest: Contact | None = None
        self._step_count = 0
        self._requested_s = 0.0
        self.reset_hover(np.zeros((n, 3)) + [0.0, 0.0, 1.0], np.zeros(n))

    # -- set-up and commands -------------------------------------------------------------
    def reset_hover(self, positions_world: np.ndarray, yaws_rad: np.ndarray) -> None:
        """All vehicles at rest, level, rotors at hover speed, velocity hold; time 0."""
        positions_world = np.asarray(positions_world, float).reshape(self.n, 3)
        s = self._state
        s[:] = 0.0
        s[:, 0:3] = positions_world
        s[:, 6:10] = quat_from_euler(np.zeros(self.n), np.zeros(self.n),
                                     np.asarray(yaws_rad, float).reshape(self.n))
        s[:, OMEGA] = hover_rotor_speed_rad_s(self.params)
        self._physics.set_rotor_commands(s[:, OMEGA])
        self._saved[:] = s
        self._mode[:] = CommandMode.VELOCITY
        self._velocity_sp_yaw[:] = 0.0
        self._yaw_rate_sp[:] = 0.0
        self._thrust_sp[:] = self.params.weight_n
        self._rates_sp[:] = 0.0
        self._crashed[:] = False
        self._on_ground[:] = s[:, 2] <= 0.0
        self._touching[:] = False
        self._contacts.clear()
        self._closest = None
        self._rate.reset(np.zeros((self.n, 3)))
        self._step_count, self._requested_s = 0, 0.0

    def command_thrust_rates(self, index: int, command: ThrustRates) -> None:
        self._mode[index] = CommandMode.THRUST_RATES
        self._thrust_sp[index] = command.thrust_n
        self._rates_sp[index] = command.rates_body_rad_s

    def command_velocity_yaw_rate(self, index: int, command: VelocityYawRate) -> None:
        self._mode[index] = CommandMode.VELOCITY
        self._velocity_sp_yaw[index] = command.velocity_yaw_m_s
        self._yaw_rate_sp[index] = command.yaw_rate_rad_s

    def command_failsafe_hold(self, index: int) -> None:
        """Level, zero rates, descend at failsafe_descent_m_s, land at z = 0."""
        self._mode[index] = CommandMode.FAILSAFE

    # -- stepping ------------------------------------------------------------------------
    def advance(self, duration_s: float) -> None:
        """Run physics and inner loops for duration_s (rounded to whole physics steps;
        the rounding error does not accumulate over calls)."""
        self._requested_s += duration_s
        target = int(round(self._requested_s / self.physics_dt_s))
        state, step, dt = self._state, self._physics.step, self.physics_dt_s
        for _ in range(target - self._step_count):
            if self._step_count % self._steps_per_tick == 0:
                self._tick()
            step(dt)
            if state[:, 2].min() < 0.0:
                self._ground_contact()
            self._step_count += 1

    def _tick(self) -> None:
        s = self._state
        finite = np.isfinite(s).all(axis=1)
        if not finite.all():
            self._crashed |= ~finite
            s[~finite] = self._saved[~finite]
            s[~finite, 3:6] = 0.0
            s[~finite, 10:13] = 0.0
        self._saved[:] = s
        if self.n > 1:
            self._check_contacts()
        if self.noise_shape == "gaussian":
            noise = self._loop_rng.standard_normal((self.n, 9)) * self._sigma
        else:
            noise = (self._loop_rng.random((self.n, 9)) - 0.5) * self._sigma
        gyro = s[:, 10:13] + noise[:, 0:3]
        velocity = s[:, 3:6] + noise[:, 3:6]
        quat = s[:, 6:10]
        if self.noise:
            quat = rotate_quaternions_small(quat, noise[:, 6:9])
        thrust, rates = self._thrust_sp.copy(), self._rates_sp.copy()
        cascaded = self._mode != _RATES
        authors = self._authors
        theirs = self._mode == _VELOCITY  # flown by the authors' loop, if set
        if authors is not None:
            cascaded &= ~theirs
        if cascaded.any():
            failsafe = self._mode == _FAILSAFE
            # yaw (8) = atan2(R10, R00); rotate the yaw-frame setpoint into the world
            r00 = 1.0 - 2.0 * (quat[:, 2] ** 2 + quat[:, 3] ** 2)
            r10 = 2.0 * (quat[:, 0] * quat[:, 3] + quat[:, 1] * quat[:, 2])
            norm = np.hypot(r00, r10)
            c, s_ = r00 / norm, r10 / norm
            v_yaw = self._velocity_sp_yaw
            v_sp = np.empty((self.n, 3))
            v_sp[:, 0] = c * v_yaw[:, 0] - s_ * v_yaw[:, 1]
            v_sp[:, 1] = s_ * v_yaw[:, 0] + c * v_yaw[:, 1]
            v_sp[:, 2] = v_yaw[:, 2]
            v_sp[failsafe] = (0.0, 0.0, -self.failsafe_descent_m_s)
            yaw_rate = np.where(failsafe, 0.0, self._yaw_rate_sp)
            c_thrust, c_rates = self._cascade(v_sp, yaw_rate, velocity, quat, gyro)
            thrust[cascaded], rates[cascaded] = c_thrust[cascaded], c_rates[cascaded]
        omega_cmd = self._rate(thrust, rates, gyro)
        rate_mode = self._mode == _RATES
        if authors is not None and rate_mode.any():  # their mode 5 flies thrust and rates
            r_thrust, r_moments = authors_rate_mode(self.params, thrust[rate_mode],
                                                    rates[rate_mode], gyro[rate_mode])
            omega_cmd[rate_mode] = self._mix(np.column_stack([r_thrust, r_moments]))
        if authors is not None and theirs.any():
            a_thrust, a_moments = authors(
                self._velocity_sp_yaw[theirs], self._yaw_rate_sp[theirs], velocity[theirs],
                quat[theirs], gyro[theirs])
            omega_cmd[theirs] = self._mix(np.column_stack([a_thrust, a_moments]))
        idle = self._crashed | ((self._mode == _FAILSAFE) & self._on_ground)
        if idle.any():
            omega_cmd[idle] = self.params.rotor_speed_min_rad_s
        self._physics.set_rotor_commands(omega_cmd)
        self._on_ground[:] = False

    def _check_contacts(self) -> None:
        """Record every pair that has come into contact since the last tick."""
        a, b = self._pairs
        gaps = np.linalg.norm(self._state[a, 0:3] - self._state[b, 0:3], axis=1)
        touching = gaps < self.params.contact_distance_m
        for k in np.flatnonzero(touching & ~self._touching):
            self._contacts.append(Contact(self.time_s, int(a[k]), int(b[k]), float(gaps[k])))
        self._touching = touching
        nearest = int(np.argmin(gaps)) if len(gaps) else -1
        if nearest >= 0 and (self._closest is None or gaps[nearest] < self._closest.distance_m):
            self._closest = Contact(self.time_s, int(a[nearest]), int(b[nearest]),
                                    float(gaps[nearest]))

    def _ground_contact(self) -> None:
        s = self._state
        below = s[:, 2] < 0.0
        speed = np.linalg.norm(s[below, 3:6], axis=1)
        self._crashed[np.flatnonzero(below)[speed > self.crash_speed_m_s]] = True
        s[below, 2] = 0.0
        s[below, 3:6] = 0.0
        s[below, 10:13] = 0.0
        self._on_ground |= below

    # -- true state and sensors ----------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self._step_count * self.physics_dt_s

    @property
    def positions_world(self) -> np.ndarray:
        return self._state[:, 0:3].copy()

    @property
    def velocities_world(self) -> np.ndarray:
        return self._state[:, 3:6].copy()

    @property
    def quaternions(self) -> np.ndarray:
        return self._state[:, 6:10].copy()

    @property
    def rates_body(self) -> np.ndarray:
        return self._state[:, 10:13].copy()

    @property
    def rotor_speeds_rad_s(self) -> np.ndarray:
        return self._state[:, OMEGA].copy()

    @property
    def yaws_rad(self) -> np.ndarray:
        return np.asarray(yaw_from_quaternion(self._state[:, 6:10]), float)

    @property
    def modes(self) -> list[CommandMode]:
        """Each vehicle's command mode."""
        return [CommandMode(mode) for mode in self._mode]

    def landed(self) -> np.ndarray:
        """(n,) bool: resting on the ground (z = 0) at the last step."""
        return self._state[:, 2] <= 0.0

    def crashed(self) -> np.ndarray:
        return self._crashed.copy()

    def contacts(self) -> list[Contact]:
        """Every vehicle-vehicle collision so far (a pair counts again after it separated)."""
        return list(self._contacts)

    def closest_approach(self) -> Contact | None:
        """The smallest distance between two vehicles so far (None with one vehicle)."""
        return self._closest

    def sensed_state(self, index: int) -> VehicleState:
        """Noisy onboard estimate of vehicle `index` (sensed_states([index])[0])."""
        return self.sensed_states([index])[0]

    def sensed_states(self, indices: Sequence[int] | np.ndarray | None = None
                      ) -> list[VehicleState]:
        """Noisy onboard estimates of the vehicles `indices` (default: all), in that order,
        from their own Generator (reading them does not change the simulated trajectory).
        accel_body_m_s2 is the specific force, body FLU.

        One batch, the same numbers as reading the vehicles one at a time: the draws are
        taken per vehicle in the order attitude, gyro, velocity, accelerometer (3 each),
        and each vehicle's thrust is its own (1, 4) @ (4,) product, as a single row's
        (a batched matmul sums in another order, which changes the last bits)."""
        rows = np.arange(self.n) if indices is None else np.asarray(indices, int)
        p, s = self.params, self._state[rows]
        accel = np.zeros((len(rows), 3))
        w2 = s[:, OMEGA] * s[:, OMEGA]
        thrust_row = self._mixer_thrust_row
        for k in range(len(rows)):
            accel[k, 2] = (w2[k : k + 1] @ thrust_row)[0] / p.mass_kg
        grounded = s[:, 2] <= 0.0
        if grounded.any():  # resting: the specific force is gravity's reaction, R^T e3 g
            accel[grounded] = quat_to_rotation(s[grounded, 6:10])[:, 2, :] * GRAVITY_M_S2
        quat, rates = s[:, 6:10].copy(), s[:, 10:13].copy()
        velocity = s[:, 3:6].copy()
        if self.noise:
            noise = draw_noise(self._sensor_rng, self._sensor_sigmas, (len(rows), 12),
                               self.noise_shape)
            quat = quat_multiply(quat, rotation_vector_to_quaternion(noise[:, 0:3]))
            rates += noise[:, 3:6]
            velocity += noise[:, 6:9]
            accel += noise[:, 9:12]
        stamp_s = self.time_s
        return [VehicleState(stamp_s=stamp_s, quaternion=quat[k], rates_body_rad_s=rates[k],
                             velocity_world_m_s=velocity[k], accel_body_m_s2=accel[k])
                for k in range(len(rows))]
