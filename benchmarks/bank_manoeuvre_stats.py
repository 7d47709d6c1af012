"""How the banked (optimised) transitions fly into their inverted gate: per transition the
peak |roll rate| and |pitch rate| before the pass, and the mean thrust action a_0 over the
last 10 steps before it (-1: zero thrust, +1: T_max); printed as p10 / p50 / p90.

    .venv/bin/python benchmarks/bank_manoeuvre_stats.py [results/transitions/bank.npz]
"""

import sys

import numpy as np

from aster_jax import transitions


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    bank = transitions.load_bank(argv[0] if argv else "results/transitions/bank.npz")
    omega = np.asarray(bank.states.omega)
    actions = np.asarray(bank.actions)
    t_pass = np.asarray(bank.t_pass)
    peak_x = np.array([np.abs(omega[i, :n, 0]).max() for i, n in enumerate(t_pass)])
    peak_y = np.array([np.abs(omega[i, :n, 1]).max() for i, n in enumerate(t_pass)])
    thrust = np.array([actions[i, max(0, n - 10):n, 0].mean() for i, n in enumerate(t_pass)])
    pct = lambda x: " / ".join(f"{v:.2f}" for v in np.percentile(x, [10, 50, 90]))  # noqa: E731
    print(f"{bank.size} transitions, pass after {pct(t_pass * 0.01)} s")
    print(f"peak |omega_x| (rad/s): {pct(peak_x)}")
    print(f"peak |omega_y| (rad/s): {pct(peak_y)}")
    print(f"mean thrust action over the last 10 steps: {pct(thrust)}")


if __name__ == "__main__":
    main()
