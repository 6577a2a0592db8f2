"""The numba kernels of fast physics (:mod:`lafite_core.envs.fast_physics`): the arm's state read
out of MuJoCo's arrays and robosuite 1.5.2's OSC_POSITION torques.

Compiled once and cached under ``NUMBA_CACHE_DIR``, which :func:`set_numba_cache_dir` points at
``~/.cache/lafite/numba`` unless set; it runs before numba is imported, so importing this module
never writes a cache into site-packages. A cache folder that cannot be written compiles in memory.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np


def set_numba_cache_dir() -> None:
    """Point numba's cache at a writable per-user folder (never site-packages), unless already set."""
    if "NUMBA_CACHE_DIR" not in os.environ:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        os.environ["NUMBA_CACHE_DIR"] = str(Path(base) / "lafite" / "numba")


set_numba_cache_dir()

import numba  # noqa: E402  (NUMBA_CACHE_DIR must be set before numba is imported)


def _cache_writable() -> bool:
    """Whether the numba cache folder can be written (else compile in memory, ~5 s per process)."""
    import tempfile

    try:
        folder = Path(os.environ["NUMBA_CACHE_DIR"])
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


_CACHE = _cache_writable()

_KP_NULL = 10.0
_KD_NULL = math.sqrt(_KP_NULL) * 2


@numba.njit(cache=_CACHE)
def _spd_inverse(a):
    """Inverse of a small symmetric positive-definite matrix (Cholesky, then triangular solves)."""
    n = a.shape[0]
    low = np.zeros((n, n))
    for j in range(n):
        acc = a[j, j]
        for k in range(j):
            acc -= low[j, k] * low[j, k]
        low[j, j] = math.sqrt(acc)
        for i in range(j + 1, n):
            acc = a[i, j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            low[i, j] = acc / low[j, j]
    inv = np.zeros((n, n))
    col = np.zeros(n)
    for c in range(n):
        # forward: low y = e_c; back: low^T x = y
        for i in range(n):
            acc = 1.0 if i == c else 0.0
            for k in range(i):
                acc -= low[i, k] * col[k]
            col[i] = acc / low[i, i]
        for i in range(n - 1, -1, -1):
            acc = col[i]
            for k in range(i + 1, n):
                acc -= low[k, i] * inv[k, c]
            inv[i, c] = acc / low[i, i]
    return inv


@numba.njit(cache=_CACHE)
def read_arm_state(jac, qpos, qvel, full_m, site_xpos, site_xmat, sid, dof, qpos_idx, state_j, mass, vel, x, r, q, qd):
    """Copy the arm's state out of MuJoCo's arrays, as robosuite's ``Controller.update`` does."""
    n = dof.shape[0]
    nv = qvel.shape[0]
    for i in range(6):
        acc = 0.0
        for k in range(nv):
            acc += jac[i, k] * qvel[k]
        vel[i] = acc
        for j in range(n):
            state_j[i, j] = jac[i, dof[j]]
    for i in range(n):
        for j in range(n):
            mass[i, j] = full_m[dof[i], dof[j]]
        q[i] = qpos[qpos_idx[i]]
        qd[i] = qvel[dof[i]]
    for i in range(3):
        x[i] = site_xpos[sid, i]
        for j in range(3):
            r[i, j] = site_xmat[sid, 3 * i + j]


@numba.njit(cache=_CACHE)
def osc_position_torques(x, r, vel, jac, mass, q, qd, q0, goal_world_pos, goal_world_ori, kp, kd, bias, lo, hi, out):
    """robosuite 1.5.2's OSC torques (uncoupled position/orientation, fixed impedance), clipped.

    ``goal_world_pos``/``goal_world_ori`` are the goal in world coordinates, ``vel`` is the hand's
    linear then angular velocity, ``bias`` the arm's ``qfrc_bias``; ``out`` receives the torques
    clipped to ``[lo, hi]``.
    """
    n = q.shape[0]
    # orientation_error(desired=goal_world_ori, current=r)
    e_r = np.zeros(3)
    for c in range(3):
        a0, a1, a2 = r[0, c], r[1, c], r[2, c]
        b0, b1, b2 = goal_world_ori[0, c], goal_world_ori[1, c], goal_world_ori[2, c]
        e_r[0] += a1 * b2 - a2 * b1
        e_r[1] += a2 * b0 - a0 * b2
        e_r[2] += a0 * b1 - a1 * b0
    force = np.empty(3)
    torque = np.empty(3)
    for i in range(3):
        force[i] = (goal_world_pos[i] - x[i]) * kp[i] + (-vel[i]) * kd[i]
        torque[i] = 0.5 * e_r[i] * kp[3 + i] + (-vel[3 + i]) * kd[3 + i]
    m_inv = _spd_inverse(mass)
    jm = np.dot(jac, m_inv)  # J M^-1, 6 x n
    lam_full = _spd_inverse(np.dot(jm, jac.T))
    lam_pos = _spd_inverse(np.dot(jm[0:3], jac[0:3].T))
    lam_ori = _spd_inverse(np.dot(jm[3:6], jac[3:6].T))
    wrench = np.empty(6)
    wrench[0:3] = np.dot(lam_pos, force)
    wrench[3:6] = np.dot(lam_ori, torque)
    tau = np.dot(jac.T, wrench) + bias
    # nullspace: N^T M (kp (q0 - q) - kd qdot), N = I - M^-1 J^T Lambda J
    jbar = np.dot(jm.T, lam_full)  # M^-1 J^T Lambda (M^-1 is symmetric)
    null = np.eye(n) - np.dot(jbar, jac)
    pose = np.dot(mass, _KP_NULL * (q0 - q) - _KD_NULL * qd)
    tau += np.dot(null.T, pose)
    for i in range(n):
        out[i] = min(max(tau[i], lo[i]), hi[i])
