"""A velocity-level consensus formation controller: an example of the controller interface
(agents/controller.py) that commands velocity, as most published formation laws do. Flown with

    formation simulate swarm16 --controller examples/velocity_consensus.py:VelocityConsensus
    formation run swarm16 --lockstep --controller examples/velocity_consensus.py:VelocityConsensus

Each follower i keeps an estimate (p0_i, v0_i) of the leader: the leader's own state when it
hears the leader, else the mean of its trusted neighbours' estimates (``msg.p_est_m``,
``msg.v_est_mps``, brought to now with ``predicted_xyz``), and asks its autopilot for

    v_i = v0_i + k0 ((p0_i + d_i0) - p_i) + k sum_j a_ij ((p_j - d_j0) - (p_i - d_i0))

over the neighbours j it trusts now (d_00 = 0: the leader is one for those that hear it). The
autopilot's position controller (PX4's velocity PID, MPC_* parameters) turns v_i into thrust and
attitude; the agent sends it as SET_POSITION_TARGET_LOCAL_NED. The estimate is published as the
message's leader estimate, so that neighbours read it without a payload.
"""
from __future__ import annotations

import numpy as np

from agents.controller import ControllerContext, Velocity


class VelocityConsensus:
    """params: k0 [1/s] (default 1.5), the pull to the slot the leader estimate gives; k [1/s]
    (default 0.3), the pull to the neighbours' formation variables."""

    def __init__(self, ctx: ControllerContext) -> None:
        self.k0 = float(ctx.params.get("k0", 1.5))
        self.k = float(ctx.params.get("k", 0.3))
        self.weights = dict(ctx.neighbours)  # a_ij of (6), the leader (0) included if it is one
        self.offsets = {j: np.asarray(ctx.offsets_m[j], dtype=float) for j in (ctx.label, *self.weights)}
        self.offset = self.offsets[ctx.label]

    def outer_step(self, k, t_s, p_m, v_mps, att_rad, inbox):
        xi = p_m - self.offset  # where this vehicle's position puts the leader
        p0, v0, a0, weight = np.zeros(3), np.zeros(3), np.zeros(3), 0.0
        coupling = np.zeros(3)
        for j, msg in inbox.items():  # the neighbours trusted now (never empty: the shell holds then)
            p_est, v_est, p_j, _ = msg.predicted_xyz(t_s)
            a_ij = self.weights[j]
            coupling += a_ij * (np.asarray(p_j) - self.offsets[j] - xi)
            if 0 not in inbox or j == 0:  # the leader's own state when heard, else the neighbours' mean
                p0 += a_ij * np.asarray(p_est)
                v0 += a_ij * np.asarray(v_est)
                a0 += a_ij * msg.v_est_rate_mps2
                weight += a_ij
        p0, v0, a0 = p0 / weight, v0 / weight, a0 / weight
        v_sp = v0 + self.k0 * (p0 - xi) + self.k * coupling
        return Velocity(v_sp, leader_estimate=(p0, v0, v0, a0))
