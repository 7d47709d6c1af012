"""An independent MuJoCo model of the quadrotor-cable-payload system (the referee).

Owns nothing the training program uses: it exists so that ``dynamics.py`` can be checked
against a real engine (SPEC §3, "a real engine is the referee") and so that the benchmark can
compare throughput with batched MuJoCo. Nothing here imports the JAX physics.

Model (MJCF built from a ``DynamicsParams``; see ``build_mjcf``)
-----------------------------------------------------------------
* ``quad``: free joint, mass ``m_q``, diagonal inertia ``params.inertia`` at the body origin.
  A site ``quad_site`` at the centre, aligned with the body frame, carries four ``general``
  actuators with gears ``(0 0 1 0 0 0)`` (thrust, N, along body z) and ``(0 0 0 1 0 0)`` ..
  ``(0 0 0 0 0 1)`` (body moments, N m). A site actuator applies its wrench in the site frame,
  so the controls are exactly ``step_force``'s (thrust along body z, moment in body frame).
* ``payload``: free joint, mass ``m_l``, a point mass in practice (inertia 1e-7 kg m^2; nothing
  acts on its rotation because the cable is attached at its centre).
* cable: a spatial tendon ``quad_site -> payload_site``, ``limited`` with ``range = [0, l]``.
  The lower limit is never reached (a length is never < 0), so only the upper limit acts: a
  one-sided constraint, a rope that can go slack. MuJoCo's constraint is soft: ``solref``
  ``(2 timestep, DAMPRATIO = 10)`` (the stiffest time constant MuJoCo accepts; overdamped,
  because a critically damped soft constraint hit at speed springs back with e ~ 0.2, while
  at 10 the rebound is ~0.2 % of the impact speed: e ~ 0 as in ``dynamics.py``) and
  ``solimp (0.99, 0.999, 1e-4)``. Measured stretch: < 0.04 mm while swinging taut, ~0.2 mm
  at a 2.4 m/s re-tautening.
* gravity ``[0, 0, -g]``, no collisions (contact disabled, contype/conaffinity 0), no drag,
  semi-implicit Euler, ``timestep`` 1e-4 s by default (100 MuJoCo steps per 0.01 s control
  step).

State mapping (``SystemState`` <-> MuJoCo)
-----------------------------------------
``qpos = [x_q, quat_q (w,x,y,z), x_l, quat_l]``, ``qvel = [v_q, omega_q, v_l, omega_l]``.
MuJoCo's free-joint angular velocity is expressed in the body frame, like ``SystemState.omega``;
linear velocities are world-frame in both. The quaternion convention (w, x, y, z), body -> world,
is the same as ``so3``.

Drag is not modelled here (the referee compares with ``drag_q = drag_l = 0``), nor the rate
loop / motor lag (compare with ``dynamics.step_force``).
"""

from __future__ import annotations

import mujoco
import numpy as np

CONTROL_DT = 0.01  # s, one control (env) step, as ``DynamicsParams.dt``
DEFAULT_TIMESTEP = 1e-4  # s, MuJoCo timestep of the referee
# Damping ratio of the cable constraint. Critically damped (1) a soft constraint that starts
# stretching at the impact velocity springs back with e ~ 0.2; at 10 (overdamped) the measured
# rebound is ~0.2 % of the impact speed, i.e. e ~ 0 as in dynamics.py.
DAMPRATIO = 10.0

_MJCF = """
<mujoco model="aster_quad_payload">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep:.9g}" gravity="0 0 {gz:.9g}" integrator="Euler" solver="{solver}">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <body name="quad" pos="0 0 1">
      <freejoint name="quad_free"/>
      <inertial pos="0 0 0" mass="{m_q:.9g}" diaginertia="{ix:.9g} {iy:.9g} {iz:.9g}"/>
      <geom type="box" size="0.08 0.08 0.015" mass="0" rgba="0.2 0.2 0.8 1"/>
      <site name="quad_site" pos="0 0 0" size="0.01"/>
    </body>
    <body name="payload" pos="0 0 {zl:.9g}">
      <freejoint name="payload_free"/>
      <inertial pos="0 0 0" mass="{m_l:.9g}" diaginertia="1e-7 1e-7 1e-7"/>
      <geom type="sphere" size="0.02" mass="0" rgba="0.8 0.2 0.2 1"/>
      <site name="payload_site" pos="0 0 0" size="0.005"/>
    </body>
  </worldbody>
  <tendon>
    <spatial name="cable" limited="true" range="0 {l:.9g}"
             solreflimit="{tc:.9g} {dampratio:.9g}" solimplimit="0.99 0.999 0.0001">
      <site site="quad_site"/>
      <site site="payload_site"/>
    </spatial>
  </tendon>
  <actuator>
    <general name="thrust" site="quad_site" gear="0 0 1 0 0 0"/>
    <general name="mx" site="quad_site" gear="0 0 0 1 0 0"/>
    <general name="my" site="quad_site" gear="0 0 0 0 1 0"/>
    <general name="mz" site="quad_site" gear="0 0 0 0 0 1"/>
  </actuator>
</mujoco>
"""


def build_mjcf(params, timestep: float = DEFAULT_TIMESTEP, solver: str = "Newton") -> str:
    """MJCF text of the system with the constants of ``params`` (a ``DynamicsParams``).

    ``timestep`` must divide 0.01 s. The cable's ``solref`` time constant is ``2 timestep``
    (MuJoCo's lower bound for a stable soft constraint). ``solver``: MuJoCo's constraint
    solver (``Newton``, MuJoCo's default, for the referee; with this single constraint ``PGS``
    gives the same answer and is ~1.3x faster per step, so the benchmark uses it).
    """
    if solver not in ("Newton", "CG", "PGS"):
        raise ValueError(f"unknown MuJoCo solver {solver!r}")
    n = CONTROL_DT / timestep
    if abs(n - round(n)) > 1e-6:
        raise ValueError(f"timestep {timestep} must divide the control step {CONTROL_DT}")
    inertia = np.asarray(params.inertia, dtype=float)
    l = float(params.l)
    return _MJCF.format(
        timestep=timestep,
        gz=-float(params.g),
        m_q=float(params.m_q),
        m_l=float(params.m_l),
        ix=inertia[0],
        iy=inertia[1],
        iz=inertia[2],
        l=l,
        zl=1.0 - l,
        tc=2.0 * timestep,
        dampratio=DAMPRATIO,
        solver=solver,
    )


def build_model(params, timestep: float = DEFAULT_TIMESTEP, solver: str = "Newton") -> mujoco.MjModel:
    """Compiled ``MjModel`` of ``build_mjcf(params, timestep, solver)``."""
    return mujoco.MjModel.from_xml_string(build_mjcf(params, timestep, solver))


def steps_per_control(model: mujoco.MjModel) -> int:
    """Number of MuJoCo timesteps in one 0.01 s control step."""
    return int(round(CONTROL_DT / model.opt.timestep))


def set_state(model: mujoco.MjModel, data: mujoco.MjData, state) -> None:
    """Write a (single, unbatched) ``SystemState`` into ``data`` and run ``mj_forward``.

    The thrust / tension / phase fields are not part of MuJoCo's state (controls are inputs).
    """
    mujoco.mj_resetData(model, data)
    data.qpos[0:3] = np.asarray(state.x_q, dtype=float)
    data.qpos[3:7] = np.asarray(state.quat, dtype=float)
    data.qpos[7:10] = np.asarray(state.x_l, dtype=float)
    data.qpos[10:14] = [1.0, 0.0, 0.0, 0.0]
    data.qvel[0:3] = np.asarray(state.v_q, dtype=float)
    data.qvel[3:6] = np.asarray(state.omega, dtype=float)
    data.qvel[6:9] = np.asarray(state.v_l, dtype=float)
    data.qvel[9:12] = 0.0
    mujoco.mj_forward(model, data)


def cable_force(data: mujoco.MjData) -> float:
    """Cable tension (N) that MuJoCo applied in its last step (0 when slack)."""
    if data.nefc == 0:
        return 0.0
    limit = data.efc_type == mujoco.mjtConstraint.mjCNSTR_LIMIT_TENDON
    return float(np.sum(data.efc_force[limit]))


def get_state(data: mujoco.MjData) -> dict[str, np.ndarray]:
    """Positions, velocities, attitude and rates of ``data`` (copies), ``SystemState`` names,
    and ``cable_length`` (m, the tendon length: > l only by the soft constraint's stretch)."""
    return dict(
        x_q=data.qpos[0:3].copy(),
        quat=data.qpos[3:7].copy(),
        x_l=data.qpos[7:10].copy(),
        v_q=data.qvel[0:3].copy(),
        omega=data.qvel[3:6].copy(),
        v_l=data.qvel[6:9].copy(),
        cable_length=np.array(data.ten_length[0]),
    )


def simulate(model: mujoco.MjModel, state, thrust, moment) -> dict[str, np.ndarray]:
    """Simulate ``N`` control steps of 0.01 s from ``state`` (a ``SystemState``).

    ``thrust`` (N,) [N] and ``moment`` (N, 3) [N m, body frame] are held constant over each
    control step (as ``dynamics.step_force`` holds them). Returns ``get_state``'s dict with a
    leading axis of length ``N``: the state at the END of each control step, plus ``tension``:
    the mean cable force over each control step (impulse / 0.01 s, as ``SystemState.tension``).
    """
    thrust = np.asarray(thrust, dtype=float).reshape(-1)
    moment = np.asarray(moment, dtype=float).reshape(-1, 3)
    if len(thrust) != len(moment):
        raise ValueError("thrust and moment sequences must have the same length")
    data = mujoco.MjData(model)
    set_state(model, data, state)
    n_sub = steps_per_control(model)
    out = []
    for t, m in zip(thrust, moment):
        data.ctrl[:] = [t, m[0], m[1], m[2]]
        impulse = 0.0
        for _ in range(n_sub):
            mujoco.mj_step(model, data)
            impulse += cable_force(data)  # the force used during that step
        rec = get_state(data)
        rec["tension"] = np.array(impulse / n_sub)
        out.append(rec)
    return {k: np.stack([o[k] for o in out]) for k in out[0]}
