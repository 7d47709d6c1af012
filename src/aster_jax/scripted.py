"""Scripted manoeuvres of the hybrid dynamics, with a figure: the smallest real thing to run.

Owns ``simulate(name, seconds)`` (returns the stacked states) and ``run_and_plot`` (used by
``aster-jax simulate`` and the notebooks). Uses only ``dynamics``; no policy, no env.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

from aster_jax import dynamics as dyn

MANOEUVRES = ("hover", "swing", "toss")


def initial_state(params: dyn.DynamicsParams, name: str) -> dyn.SystemState:
    """Start state of a manoeuvre: hover (at rest), swing (payload 30 deg out), toss (payload
    thrown up at 2.5 m/s so that the cable goes slack and later snaps taut)."""
    x_q = jnp.array([0.0, 0.0, 2.0])
    if name == "hover":
        return dyn.hover_state(params, x_q)
    if name == "swing":
        th = jnp.deg2rad(30.0)
        return dyn.make_state(params, x_q, x_l=x_q + params.l * jnp.array([jnp.sin(th), 0.0, -jnp.cos(th)]))
    if name == "toss":
        return dyn.make_state(params, x_q, v_l=jnp.array([0.6, 0.0, 2.5]))
    raise ValueError(f"unknown manoeuvre {name!r}; choose one of {MANOEUVRES}")


def simulate(name: str, seconds: float, params: dyn.DynamicsParams | None = None) -> dyn.SystemState:
    """Fly a manoeuvre under the hover command for ``seconds``; returns states stacked over time
    (the initial state first)."""
    params = dyn.DynamicsParams.nominal() if params is None else params
    s0 = initial_state(params, name)
    n = int(round(seconds / params.dt))
    a_hover = dyn.hover_action(params)

    @jax.jit
    def run(s):
        def body(s, _):
            s = dyn.step(params, s, a_hover)
            return s, s

        return jax.lax.scan(body, s, None, length=n)[1]

    traj = run(s0)
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), s0, traj)


def summarize(params: dyn.DynamicsParams, traj: dyn.SystemState) -> dict:
    err = np.asarray(jax.vmap(lambda s: dyn.constraint_error(params, s))(traj))
    taut = np.asarray(traj.taut)
    return {
        "simulated_s": round(float((len(taut) - 1) * params.dt), 3),
        "slack_time_s": round(float((~taut).sum() * params.dt), 3),
        "max_tension_N": round(float(np.max(traj.tension)), 4),
        "max_constraint_error_taut_m": float(np.max(np.abs(err[taut]))) if taut.any() else 0.0,
        "max_stretch_m": float(max(np.max(err), 0.0)),
        "quadrotor_drift_m": round(float(np.linalg.norm(traj.x_q[-1] - traj.x_q[0])), 6),
    }


def plot(params: dyn.DynamicsParams, traj: dyn.SystemState, title: str, out: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = params.dt * np.arange(len(traj.taut))
    taut = np.asarray(traj.taut)
    xq, xl = np.asarray(traj.x_q), np.asarray(traj.x_l)
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    ax[0].plot(xq[:, 0], xq[:, 2], label="quadrotor")
    ax[0].plot(xl[:, 0], xl[:, 2], "--", label="payload")
    for i in range(0, len(t), max(len(t) // 12, 1)):
        ax[0].plot([xq[i, 0], xl[i, 0]], [xq[i, 2], xl[i, 2]], color="0.6", lw=0.8)
    ax[0].set(xlabel="x [m]", ylabel="z [m]", title="side view (grey: cable)")
    ax[0].axis("equal")
    ax[0].legend()
    ax[1].plot(t, traj.tension, color="C3")
    ax[1].fill_between(t, 0, 1, where=~taut, color="C1", alpha=0.25, transform=ax[1].get_xaxis_transform(), label="slack")
    ax[1].set(xlabel="t [s]", ylabel="tension [N]", title="cable tension")
    ax[1].legend()
    err = np.asarray(jax.vmap(lambda s: dyn.constraint_error(params, s))(traj))
    ax[2].plot(t, err * 1e3)
    ax[2].set(xlabel="t [s]", ylabel="|x_l - x_q| - l [mm]", title="cable constraint")
    fig.suptitle(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def run_and_plot(name: str, seconds: float, out: str) -> dict:
    params = dyn.DynamicsParams.nominal()
    traj = simulate(name, seconds, params)
    summary = summarize(params, traj)
    summary["figure"] = plot(params, traj, f"scripted manoeuvre: {name} under hover thrust", out)
    return summary
