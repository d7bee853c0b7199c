"""The project's PD law and the identified joint model on Newton's ``SolverFeatherstone``, taped by ``wp.Tape``.

One control step (200 Hz) computes the motor torque from the measured-style state and holds it (zero-order hold)
over ``substeps`` physics steps; each physics step adds the joint's own viscous and smooth Coulomb friction
(``sysid.params``). Shooting segments run side by side, one per world of the model.

Two things make Featherstone's step tape-able over many steps (Newton 1.8):

* The solver keeps its mass matrix, Jacobian and Cholesky factor (``M, J, P, H, L``) in arrays it reuses at every
  step; a backward pass needs each step's own values, so every physics step gets its own set (swapped in before the
  step).
* The armature enters the mass matrix only inside the Cholesky factorisation, whose adjoint is a no-op in Newton
  (gradients go through the linear solve, into ``H``). The effective matrix is ``H + diag(armature)``, so
  ``dL/d armature_k = dL/dH_kk``: a callable inserted on the tape right after each step's factorisation adds the
  diagonal of ``H.grad`` into the armature's gradient, in the backward pass just after the solve's adjoint fills it
  and before the product that forms ``H`` consumes (zeroes) it.

Featherstone is float32 only (its matrices and kernels are ``wp.float32``); the loss is accumulated in float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import newton
import numpy as np
import warp as wp
from newton._src.solvers.featherstone.kernels import eval_dense_cholesky_batched

from sysid.hanging import HangingRobot
from sysid.params import PARAM_NAMES, JointParams

CONTROL_DT = 0.005  # s, the project's PD rate (SimCfg.physics_dt, 200 Hz)


@wp.kernel
def broadcast_joint_values_kernel(
    values: wp.array[float],  # (J,) per-joint value
    out: wp.array[float],  # out (W * J,) per-dof value, world after world
):
    w, j = wp.tid()
    out[w * values.shape[0] + j] = values[j]


@wp.kernel
def motor_torque_kernel(
    joint_q: wp.array[float],  # (W * J,) rad
    joint_qd: wp.array[float],  # (W * J,) rad/s
    target: wp.array3d[float],  # (S, W, J) rad, commanded position targets
    step: int,  # control step index into ``target``
    strength: wp.array[float],  # (J,) motor strength scale
    effort_limit: wp.array[float],  # (J,) N m
    kp: float,  # N m/rad
    kd: float,  # N m s/rad
    tau_motor: wp.array[float],  # out (W * J,) N m
):
    w, j = wp.tid()
    i = w * strength.shape[0] + j
    tau = strength[j] * (kp * (target[step, w, j] - joint_q[i]) - kd * joint_qd[i])
    tau_motor[i] = wp.clamp(tau, -effort_limit[j], effort_limit[j])


@wp.kernel
def joint_torque_kernel(
    joint_qd: wp.array[float],  # (W * J,) rad/s
    tau_motor: wp.array[float],  # (W * J,) N m, held over the control step
    damping: wp.array[float],  # (J,) N m s/rad
    friction: wp.array[float],  # (J,) N m
    friction_eps: float,  # rad/s, tanh smoothing of the Coulomb friction
    joint_f: wp.array[float],  # out (W * J,) N m, the generalized force of the physics step
):
    w, j = wp.tid()
    i = w * damping.shape[0] + j
    qd = joint_qd[i]
    joint_f[i] = tau_motor[i] - damping[j] * qd - friction[j] * wp.tanh(qd / friction_eps)


@wp.kernel
def tracking_loss_kernel(
    joint_q: wp.array[float],  # (W * J,) rad, simulated at the end of control step ``step``
    joint_qd: wp.array[float],  # (W * J,) rad/s
    q_meas: wp.array3d[float],  # (S, W, J) rad, measured at the end of each control step
    qd_meas: wp.array3d[float],  # (S, W, J) rad/s
    step: int,
    weight_q: wp.array[float],  # (J,) 1/rad^2, already divided by the number of terms
    weight_qd: wp.array[float],  # (J,) s^2/rad^2
    loss: wp.array[wp.float64],  # (1,) accumulated
):
    w, j = wp.tid()
    i = w * weight_q.shape[0] + j
    eq = wp.float64(joint_q[i] - q_meas[step, w, j])
    ev = wp.float64(joint_qd[i] - qd_meas[step, w, j])
    wp.atomic_add(loss, 0, wp.float64(weight_q[j]) * eq * eq + wp.float64(weight_qd[j]) * ev * ev)


@wp.kernel
def armature_grad_from_mass_matrix_kernel(
    H_start: wp.array[int],  # (A,) offset of each articulation's H
    H_rows: wp.array[int],  # (A,) dofs of each articulation
    dof_start: wp.array[int],  # (A,) first dof of each articulation
    H_grad: wp.array[float],  # adjoint of the step's joint-space mass matrix H (row-major blocks)
    armature_grad: wp.array[float],  # (W * J,) accumulated: dL/d armature += diag(dL/dH)
):
    a = wp.tid()
    n = H_rows[a]
    for k in range(n):
        armature_grad[dof_start[a] + k] += H_grad[H_start[a] + k * n + k]


@dataclass
class Segments:
    """Shooting segments: ``W`` stretches of ``S`` control steps, each started from its measured state.

    ``q0``, ``qd0`` (W, J): the measured state at each segment's start (rad, rad/s); ``target`` (S, W, J): the
    commanded positions held over each control step; ``q``, ``qd`` (S, W, J): the measured state at the end of each
    control step.
    """

    q0: np.ndarray
    qd0: np.ndarray
    target: np.ndarray
    q: np.ndarray
    qd: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.target.shape


class SegmentRollout:
    """Taped rollout of all shooting segments (``robot.worlds`` of them, ``steps`` control steps each).

    Args:
        robot: the hanging model, one world per segment.
        steps: control steps per segment.
        substeps: physics steps per control step (``CONTROL_DT / substeps`` each).
        kp, kd: the PD gains (N m/rad, N m s/rad).
        friction_eps: tanh smoothing velocity of the Coulomb friction (rad/s).
        weight_q, weight_qd: (J,) loss weights (1/rad^2, s^2/rad^2); the loss is
            ``sum_{s,w,j} (weight_q_j e_q^2 + weight_qd_j e_qd^2) / (S W)``.
    """

    def __init__(
        self,
        robot: HangingRobot,
        steps: int,
        *,
        substeps: int,
        kp: float,
        kd: float,
        friction_eps: float,
        weight_q: np.ndarray,
        weight_qd: np.ndarray,
    ) -> None:
        if steps < 1 or substeps < 1:
            raise ValueError(f"steps and substeps must be >= 1, got {steps}, {substeps}")
        self.robot = robot
        self.model = robot.model
        self.steps = steps
        self.substeps = substeps
        self.kp = float(kp)
        self.kd = float(kd)
        self.friction_eps = float(friction_eps)
        W, J = robot.worlds, robot.num_joints
        dev = self.model.device
        self.solver = newton.solvers.SolverFeatherstone(self.model, angular_damping=0.0)
        scale = 1.0 / (steps * W)
        self.weight_q = wp.array(np.asarray(weight_q, np.float32) * scale, dtype=float, device=dev)
        self.weight_qd = wp.array(np.asarray(weight_qd, np.float32) * scale, dtype=float, device=dev)
        self.effort_limit = wp.array(robot.effort_limit.astype(np.float32), dtype=float, device=dev)
        self.params = {name: wp.ones(J, dtype=float, device=dev, requires_grad=True) for name in PARAM_NAMES}
        n = steps * substeps
        self.states = [self.model.state(requires_grad=True) for _ in range(n + 1)]
        self.control = self.model.control()
        self.tau_motor = [wp.zeros(W * J, dtype=float, device=dev, requires_grad=True) for _ in range(steps)]
        self.joint_f = [wp.zeros(W * J, dtype=float, device=dev, requires_grad=True) for _ in range(n)]
        s = self.solver
        self._matrices = [
            tuple(wp.zeros_like(a, requires_grad=True) for a in (s.M, s.J, s.P, s.H, s.L)) for _ in range(n)
        ]
        self.target = wp.zeros((steps, W, J), dtype=float, device=dev)
        self.q_meas = wp.zeros((steps, W, J), dtype=float, device=dev)
        self.qd_meas = wp.zeros((steps, W, J), dtype=float, device=dev)
        self.loss = wp.zeros(1, dtype=wp.float64, device=dev, requires_grad=True)

    def set_segments(self, seg: Segments) -> None:
        """Load the segments' start states, targets and measurements (shapes as ``(steps, worlds, joints)``)."""
        want = (self.steps, self.robot.worlds, self.robot.num_joints)
        if seg.shape != want:
            raise ValueError(f"segments have shape {seg.shape}, the rollout was built for {want}")
        self.states[0].joint_q.assign(np.asarray(seg.q0, np.float32).ravel())
        self.states[0].joint_qd.assign(np.asarray(seg.qd0, np.float32).ravel())
        self.target.assign(np.asarray(seg.target, np.float32))
        self.q_meas.assign(np.asarray(seg.q, np.float32))
        self.qd_meas.assign(np.asarray(seg.qd, np.float32))

    def _set_params(self, params: JointParams) -> None:
        for name, value in params.as_dict().items():
            self.params[name].assign(value.astype(np.float32))

    def _forward(self, tape: wp.Tape | None) -> None:
        W, J = self.robot.worlds, self.robot.num_joints
        p = self.params
        s = self.solver
        dev = self.model.device
        wp.launch(
            broadcast_joint_values_kernel,
            (W, J),
            inputs=[p["armature"]],
            outputs=[self.model.joint_armature],
            device=dev,
        )
        self.loss.zero_()
        dt = CONTROL_DT / self.substeps
        k = 0
        for step in range(self.steps):
            state = self.states[k]
            wp.launch(
                motor_torque_kernel,
                (W, J),
                inputs=[
                    state.joint_q,
                    state.joint_qd,
                    self.target,
                    step,
                    p["strength"],
                    self.effort_limit,
                    self.kp,
                    self.kd,
                ],
                outputs=[self.tau_motor[step]],
                device=dev,
            )
            for _ in range(self.substeps):
                state_in, state_out = self.states[k], self.states[k + 1]
                wp.launch(
                    joint_torque_kernel,
                    (W, J),
                    inputs=[state_in.joint_qd, self.tau_motor[step], p["damping"], p["friction"], self.friction_eps],
                    outputs=[self.joint_f[k]],
                    device=dev,
                )
                self.control.joint_f = self.joint_f[k]
                s.M, s.J, s.P, s.H, s.L = self._matrices[k]
                first = len(tape.launches) if tape is not None else 0
                s.step(state_in, state_out, self.control, None, dt)
                if tape is not None:
                    self._record_armature_grad(tape, first, self._matrices[k][3])
                k += 1
            wp.launch(
                tracking_loss_kernel,
                (W, J),
                inputs=[
                    self.states[k].joint_q,
                    self.states[k].joint_qd,
                    self.q_meas,
                    self.qd_meas,
                    step,
                    self.weight_q,
                    self.weight_qd,
                ],
                outputs=[self.loss],
                device=dev,
            )

    def _record_armature_grad(self, tape: wp.Tape, first: int, H: wp.array) -> None:
        s, model = self.solver, self.model

        def backward() -> None:
            wp.launch(
                armature_grad_from_mass_matrix_kernel,
                model.articulation_count,
                inputs=[s.articulation_H_start, s.articulation_H_rows, s.articulation_dof_start, H.grad],
                outputs=[model.joint_armature.grad],
                device=model.device,
            )

        found = [
            i
            for i in range(first, len(tape.launches))
            if not callable(tape.launches[i]) and tape.launches[i][0] is eval_dense_cholesky_batched
        ]
        if len(found) != 1:
            raise RuntimeError(f"expected one Cholesky launch per Featherstone step on the tape, found {len(found)}")
        tape.launches.insert(found[0] + 1, backward)

    def loss_value(self, params: JointParams) -> float:
        """The loss (float64) for ``params``, no tape."""
        self._set_params(params)
        self._forward(None)
        return float(self.loss.numpy()[0])

    def loss_and_grad(self, params: JointParams) -> tuple[float, dict[str, np.ndarray]]:
        """The loss and its gradient ``{name: (J,) float64}`` with respect to each parameter, through ``wp.Tape``."""
        self._set_params(params)
        tape = wp.Tape()
        with tape:
            self._forward(tape)
        tape.backward(self.loss)
        grads = {name: self.params[name].grad.numpy().astype(np.float64) for name in PARAM_NAMES}
        tape.zero()
        return float(self.loss.numpy()[0]), grads

    def trajectories(self) -> tuple[np.ndarray, np.ndarray]:
        """Simulated ``q``, ``qd`` (S, W, J) at the end of each control step of the last forward pass."""
        W, J = self.robot.worlds, self.robot.num_joints
        idx = [(step + 1) * self.substeps for step in range(self.steps)]
        q = np.stack([self.states[i].joint_q.numpy().reshape(W, J) for i in idx]).astype(np.float64)
        qd = np.stack([self.states[i].joint_qd.numpy().reshape(W, J) for i in idx]).astype(np.float64)
        return q, qd


def simulate(
    robot: HangingRobot,
    params: JointParams,
    q0: np.ndarray,
    qd0: np.ndarray,
    target: np.ndarray,
    *,
    substeps: int,
    kp: float,
    kd: float,
    friction_eps: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Run the hanging robot open loop (no tape) from ``q0``, ``qd0`` (W, J) through ``target`` (T, W, J).

    Returns ``q``, ``qd`` of shape (T + 1, W, J): the start state, then the state after each control step.
    """
    T, W, J = target.shape
    if (W, J) != (robot.worlds, robot.num_joints):
        raise ValueError(f"target has {W} worlds x {J} joints, the robot {robot.worlds} x {robot.num_joints}")
    model = robot.model
    dev = model.device
    solver = newton.solvers.SolverFeatherstone(model, angular_damping=0.0)
    states = [model.state(), model.state()]
    control = model.control()
    p = {name: wp.array(v.astype(np.float32), dtype=float, device=dev) for name, v in params.as_dict().items()}
    wp.launch(broadcast_joint_values_kernel, (W, J), inputs=[p["armature"]], outputs=[model.joint_armature], device=dev)
    effort = wp.array(robot.effort_limit.astype(np.float32), dtype=float, device=dev)
    targets = wp.array(np.asarray(target, np.float32), dtype=float, device=dev)
    tau = wp.zeros(W * J, dtype=float, device=dev)
    joint_f = wp.zeros(W * J, dtype=float, device=dev)
    control.joint_f = joint_f
    states[0].joint_q.assign(np.asarray(q0, np.float32).ravel())
    states[0].joint_qd.assign(np.asarray(qd0, np.float32).ravel())
    q = np.empty((T + 1, W, J))
    qd = np.empty((T + 1, W, J))
    q[0], qd[0] = np.asarray(q0).reshape(W, J), np.asarray(qd0).reshape(W, J)
    dt = CONTROL_DT / substeps
    for step in range(T):
        state = states[0]
        wp.launch(
            motor_torque_kernel,
            (W, J),
            inputs=[state.joint_q, state.joint_qd, targets, step, p["strength"], effort, float(kp), float(kd)],
            outputs=[tau],
            device=dev,
        )
        for _ in range(substeps):
            wp.launch(
                joint_torque_kernel,
                (W, J),
                inputs=[states[0].joint_qd, tau, p["damping"], p["friction"], float(friction_eps)],
                outputs=[joint_f],
                device=dev,
            )
            solver.step(states[0], states[1], control, None, dt)
            states.reverse()
        q[step + 1] = states[0].joint_q.numpy().reshape(W, J)
        qd[step + 1] = states[0].joint_qd.numpy().reshape(W, J)
    return q, qd
