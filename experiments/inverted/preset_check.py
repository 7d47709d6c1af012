"""The package's ``--preset aster`` env of 2026-12-24 (today ``screen.py``'s arm ``aster``; the
preset has since added the height input and rsl_rl's batch) against the plug-ins that the screens
ran (issue 35): ``plugins.py`` as it was at f86c96c (before the recipe entered the package) with
``reveal.py``'s network-side transform, against ``AsterEnv(arm_config("aster").env)``: 256 envs x 300 steps of the
same random actions from the same keys, resets (roll seeds, HDSS, hover) included.

    .venv/bin/python experiments/inverted/preset_check.py     # max |diff| of obs, reward, done, x_q
"""
import importlib.util, subprocess, sys, tempfile, time
from pathlib import Path
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import jax, jax.numpy as jnp, numpy as np
import reveal
old_src = subprocess.run(["git", "show", "f86c96c:experiments/inverted/plugins.py"], cwd=HERE, check=True,
                         capture_output=True, text=True).stdout
path = Path(tempfile.mkdtemp()) / "old_plugins.py"; path.write_text(old_src)
spec = importlib.util.spec_from_file_location("old_plugins", path); old_plugins = importlib.util.module_from_spec(spec)
spec.loader.exec_module(old_plugins)
from aster_jax import config as C, env as E
from screen import arm_config
cfg = arm_config("aster").env
base = C.apply_overrides(C.preset("default"), ["env.obs.frame=heading", "env.episode.waypoint_timeout_s=2.0"]).env
old = old_plugins.RollSeedStallCostEnv(base, share=0.6)
new = E.AsterEnv(cfg)
tf = reveal.reveal_fn(base.obs, 1.5)
N, T = 256, 300
keys = jax.random.split(jax.random.PRNGKey(3), N)
def roll(env, transform):
    def f(keys, acts):
        st = jax.vmap(env.reset)(keys)
        def body(st, a):
            st = jax.vmap(env.step)(st, a)
            return st, (transform(st.obs), st.reward, st.done, st.metrics["stalled"], st.pipeline_state.sys.x_q)
        return jax.lax.scan(body, st, acts)[1]
    return jax.jit(f)
acts = jax.random.uniform(jax.random.PRNGKey(4), (T, N, 4), minval=-1, maxval=1) * jnp.array([0.3, 0.3, 0.3, 0.1]) + jnp.array([0.25, 0, 0, 0])
t0 = time.time(); a = roll(old, tf)(keys, acts); b = roll(new, lambda o: o)(keys, acts); print("compile+run", round(time.time()-t0), "s")
for name, x, y in zip(["obs", "reward", "done", "stalled", "x_q"], a, b):
    x, y = np.asarray(x), np.asarray(y)
    print(f"{name:8s} max |diff| {np.max(np.abs(x - y)):.3g}  (sum old {x.sum():.4g}, new {y.sum():.4g})")
