"""The rigidity (gradient) baseline, paper eq. (10) after Schiano et al. (IROS 2016).

    u_i    = k_c [ - sum_{j: (i,j)} P_ij beta_d_ij / d_hat
                   + sum_{k: (k,i)} Rz(psi_k - psi_i) P_ki beta_d_ki / d_hat ]
    psi_i' = k_psi sum_{j: (i,j)} (beta_ij x e3)^T beta_d_ij

It is agent i's share of k_c B^T beta_d, so it descends J = sum (1 - beta^T beta_d). The
observed agent's term is rotated from k's yaw frame into i's by Rz(psi_k - psi_i), not by its
transpose (see equations.md). Distances are unknown: 1/d is replaced by 1/d_hat.

Two options exist for the Monte Carlo study of the paper's baseline (docs/results.md, section
3), both off by default: `yaw_rotation = "authors"` rotates the observed term by
Rz(psi_i - psi_k), as the authors' public model does (GradientBearingController.m:
`Rzmat(iYj)` with iYj = yaw(observed) - yaw(observer)), the transpose of the correct
rotation; `limits = False` drops the speed and yaw-rate saturation (their model has none).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from formation.quaternion import rot_z
from formation.types import VelocityYawRate

E3 = np.array([0.0, 0.0, 1.0])
YAW_ROTATIONS = ("correct", "authors")


@dataclass(frozen=True)
class RigidityConfig:
    gain: float = 2.0
    """k_c (1/s when d_hat = 1 m). The authors' model uses 1 to 2.5."""
    yaw_gain: float = 2.0
    """k_psi for the yaw-rate term."""
    d_hat_m: float = 1.0
    """The constant replacing every unknown distance; 1 m equals dropping 1/d as the authors do."""
    max_speed_m_s: float = 2.0
    max_yaw_rate_rad_s: float = 1.0
    yaw_rotation: str = "correct"
    """'correct': Rz(psi_k - psi_i) on the observed term; 'authors': its transpose, as in the
    authors' GradientBearingController.m (a study option, never for flying)."""
    limits: bool = True
    """Saturate at max_speed_m_s and max_yaw_rate_rad_s (False: the authors' model, none)."""

    def __post_init__(self) -> None:
        if self.yaw_rotation not in YAW_ROTATIONS:
            raise ValueError(f"yaw_rotation must be one of {YAW_ROTATIONS}, "
                             f"got {self.yaw_rotation!r}")


@dataclass(frozen=True)
class ObservedBearing:
    """Agent k's measurement of this agent, beta_ki in k's yaw frame, with psi_k - psi_i."""

    bearing_k_yaw: np.ndarray
    desired_k_yaw: np.ndarray
    relative_yaw_rad: float
    observer_id: int = -1
    measured_s: float | None = None
    """When k measured it (None: unknown, used as if measured now)."""


def projector(beta: np.ndarray) -> np.ndarray:
    return np.eye(3) - np.outer(beta, beta)


def rigidity_gradient(
    own_bearings: Sequence[np.ndarray],
    own_desired: Sequence[np.ndarray],
    observed: Sequence[ObservedBearing],
    config: RigidityConfig,
) -> tuple[np.ndarray, float]:
    """Agent i's share of k_c B^T beta_d: yaw-frame velocity and yaw rate, before limits."""
    velocity = np.zeros(3)
    yaw_rate = 0.0
    for beta, beta_d in zip(own_bearings, own_desired):
        velocity -= projector(beta) @ beta_d / config.d_hat_m
        yaw_rate += float(np.cross(beta, E3) @ beta_d)
    sign = 1.0 if config.yaw_rotation == "correct" else -1.0
    for seen in observed:
        velocity += (rot_z(sign * seen.relative_yaw_rad) @ projector(seen.bearing_k_yaw)
                     @ seen.desired_k_yaw / config.d_hat_m)
    return config.gain * velocity, config.yaw_gain * yaw_rate


def rigidity_command(
    own_bearings: Sequence[np.ndarray],
    own_desired: Sequence[np.ndarray],
    observed: Sequence[ObservedBearing],
    config: RigidityConfig,
    feedforward_velocity_yaw: np.ndarray | None = None,
    feedforward_yaw_rate: float = 0.0,
) -> VelocityYawRate:
    """The gradient plus the trivial-motion feed-forward (12), saturated (config.limits)."""
    velocity, yaw_rate = rigidity_gradient(own_bearings, own_desired, observed, config)
    if feedforward_velocity_yaw is not None:
        velocity = velocity + np.asarray(feedforward_velocity_yaw, float)
    yaw_rate += feedforward_yaw_rate
    if not config.limits:
        return VelocityYawRate(velocity_yaw_m_s=velocity, yaw_rate_rad_s=float(yaw_rate))
    speed = float(np.linalg.norm(velocity))
    if speed > config.max_speed_m_s:
        velocity = velocity * (config.max_speed_m_s / speed)
    yaw_rate = float(np.clip(yaw_rate, -config.max_yaw_rate_rad_s, config.max_yaw_rate_rad_s))
    return VelocityYawRate(velocity_yaw_m_s=velocity, yaw_rate_rad_s=yaw_rate)
