"""Bearings (6)-(7): unit vectors from agent i to agent j, in i's yaw frame or body frame."""

from __future__ import annotations

import numpy as np

from formation.quaternion import quat_to_rotation, rot_z


def bearing_yaw(p_i: np.ndarray, psi_i: float, p_j: np.ndarray) -> np.ndarray:
    """(7): beta_ij = Rz(psi_i)^T (p_j - p_i) / ||p_j - p_i||, in i's yaw frame."""
    delta_world = np.asarray(p_j, float) - np.asarray(p_i, float)
    return rot_z(psi_i).T @ delta_world / np.linalg.norm(delta_world)


def edge_bearings(
    positions: np.ndarray, yaws: np.ndarray, edges: np.ndarray
) -> np.ndarray:
    """Yaw-frame bearings for every directed edge (i, j), shape (|E|, 3).

    positions: (n, 3) world positions; yaws: (n,); edges: (|E|, 2) agent indices.
    """
    edges = np.asarray(edges, int).reshape(-1, 2)
    positions = np.asarray(positions, float)
    delta_world = positions[edges[:, 1]] - positions[edges[:, 0]]
    unit_world = delta_world / np.linalg.norm(delta_world, axis=1, keepdims=True)
    rz_t = np.swapaxes(rot_z(np.asarray(yaws, float)[edges[:, 0]]), -1, -2)
    return np.einsum("eab,eb->ea", rz_t, unit_world)


def edge_distances(positions: np.ndarray, edges: np.ndarray) -> np.ndarray:
    edges = np.asarray(edges, int).reshape(-1, 2)
    positions = np.asarray(positions, float)
    return np.linalg.norm(positions[edges[:, 1]] - positions[edges[:, 0]], axis=1)


def bearing_body(p_i: np.ndarray, q_i: np.ndarray, p_j: np.ndarray) -> np.ndarray:
    """What a body-fixed camera measures: R(q_i)^T (p_j - p_i) / d_ij."""
    delta_world = np.asarray(p_j, float) - np.asarray(p_i, float)
    return quat_to_rotation(q_i).T @ delta_world / np.linalg.norm(delta_world)


def body_to_yaw_frame(bearing_body_frame: np.ndarray, q_i: np.ndarray) -> np.ndarray:
    """Re-projection (6) with roll and pitch only: x_yaw = Rz(psi)^T R(q) x_body.

    Works on one bearing (3,) or a batch (..., 3) for the same attitude q_i.
    """
    from formation.quaternion import yaw_from_quaternion

    r_yaw_from_body = rot_z(yaw_from_quaternion(q_i)).T @ quat_to_rotation(q_i)
    return np.asarray(bearing_body_frame, float) @ r_yaw_from_body.T
