"""How the deployed (deterministic) policy moves its commands on the protocol (issue 35, H20):
H20's entropy bonus trains with bang-bang exploration (``action_std.py``); does the policy it
leaves fly bang-bang too? Each policy flies the protocol's random tracks as ``aster-jax eval
RUN --track random --seed 2`` does (the deterministic policy, the nominal vehicle, the same
resets), and over the steps flown, per action (normalised, in [-1, 1]):

- ``|a|``: the mean command magnitude, and the share of steps at a limit (``|a| > 0.95``);
- ``|a_t - a_{t-1}|``: the mean change per control step (0.01 s) and the share of steps that jump
  by more than 1 (half the range), the chatter a flight computer's motors would see.

    .venv/bin/python experiments/inverted/command_rate.py RUN_OR_POLICY [...] [--num-tracks 200] [--seed 2]

``--filter ALPHA [...]``: does the policy need its chatter? Instead, the protocol's success with
the commands low-passed on the way to the vehicle, ``a = ALPHA pi(o) + (1 - ALPHA) a_prev``
(``a_prev`` is the observation's block ``a_prev``, so the policy sees the filtered command it sent, as
a flight computer that filters would show it); ALPHA 1 is the policy as trained.

The reward's smoothness term is ``-lambda_3 |a_t - a_{t-1}|`` (Euclidean) with lambda_3 = 1e-4
(Table I): a jump of 2 costs 2e-4, against a gate's 10, so training hardly prices chatter; the
vehicle's rate loop (time constants 25-40 ms) and motor lag (20 ms) filter it in the simulation.
"""
import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from action_std import ACTIONS  # noqa: E402
from protocol_passes import protocol, protocol_env  # noqa: E402

from aster_jax import evaluate, observation  # noqa: E402
from aster_jax import tracks as tr  # noqa: E402


def commands(policy, num_tracks=200, seed=2) -> tuple[np.ndarray, np.ndarray]:
    """(actions ``(steps, tracks, 4)``, flying ``(steps, tracks)``: the step is part of the
    flight, the episode not yet ended before it)."""
    env, act, keys, n_steps, tracks, _ = protocol_env(policy, num_tracks, seed)

    def one(c, _):
        st, alive = c
        a = act(st.obs)
        out = jax.vmap(env.step)(st, a)
        return (out, alive & (out.done <= 0)), (a, alive)

    def run(keys, arrays):
        st = jax.vmap(env.reset_with_track)(keys, arrays)
        return jax.lax.scan(one, (st, jnp.ones(len(tracks), bool)), None, length=n_steps)[1]

    a, alive = jax.jit(run)(keys, tr.stack_tracks(tracks))
    return np.asarray(a), np.asarray(alive)


def rates(a: np.ndarray, alive: np.ndarray) -> dict:
    """Per action: mean |a|, share at a limit, mean |a_t - a_{t-1}|, share of jumps > 1 (over
    consecutive steps both flown)."""
    flown = alive.reshape(-1)
    mag = np.abs(a).reshape(-1, 4)[flown]
    pair = (alive[1:] & alive[:-1]).reshape(-1)
    da = np.abs(np.diff(a, axis=0)).reshape(-1, 4)[pair]
    return {"mag": mag.mean(0), "limit": (mag > 0.95).mean(0), "da": da.mean(0), "jump": (da > 1.0).mean(0),
            "steps": int(flown.sum())}


def filtered_success(policy, alphas, num_tracks=200, seed=2) -> list[dict]:
    """``evaluate.summarize`` of the protocol flown with the commands low-passed at each ALPHA."""
    saved, tracks, cfg = protocol(policy, num_tracks, seed)
    i = observation.index(cfg.obs, "a_prev")
    out = []
    for alpha in alphas:
        def fn(obs, alpha=alpha):
            return alpha * saved.policy(obs) + (1.0 - alpha) * obs[i:i + 4]
        out.append(evaluate.summarize(evaluate.evaluate_tracks(fn, tracks, cfg, seed=seed).metrics))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="+")
    ap.add_argument("--num-tracks", type=int, default=200)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--filter", type=float, nargs="+", metavar="ALPHA")
    args = ap.parse_args(argv)
    if args.filter:
        print("| policy | ALPHA | tracks | mean completion s | waypoints | crashes | timeouts |")
        print("|---|---|---|---|---|---|---|")
        for path in args.policies:
            for alpha, m in zip(args.filter, filtered_success(path, args.filter, args.num_tracks, args.seed)):
                print(f"| {path} | {alpha:g} | {m['successes']}/{m['tracks']} | {m['mean_completion_time_s']:.2f} "
                      f"| {m['mean_waypoints_passed']:.2f} | {m['crashes']} | {m['timeouts']} |", flush=True)
        return 0
    print("| policy | action | mean abs(a) | at a limit | mean abs(a_t - a_t-1) | jumps > 1 | steps |")
    print("|---|---|---|---|---|---|---|")
    for path in args.policies:
        r = rates(*commands(path, args.num_tracks, args.seed))
        for i, name in enumerate(ACTIONS):
            print(f"| {path} | {name} | {r['mag'][i]:.2f} | {100 * r['limit'][i]:.0f} % | {r['da'][i]:.3f} "
                  f"| {100 * r['jump'][i]:.1f} % | {r['steps']} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
