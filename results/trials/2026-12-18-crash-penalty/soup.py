"""One-off (sixteenth session; no test). soup.py OUT SRC...: average the parameters of policies (runs, policy folders or checkpoints)."""
import shutil, sys
from pathlib import Path
import jax, jax.numpy as jnp
from aster_jax import train
out = Path(sys.argv[1]); srcs = sys.argv[2:]
pols = [train.load_policy(s) for s in srcs]
net = pols[0].network
assert all(p.network == net for p in pols)
avg = jax.tree_util.tree_map(lambda *xs: jnp.mean(jnp.stack(xs), axis=0), *[p.params for p in pols])
out.mkdir(parents=True, exist_ok=True)
run = Path(srcs[0]); run = run if (run / "config.json").exists() else run.parent.parent
shutil.copy(run / "config.json", out / "config.json")
train.save_policy(out / "policy", net, avg)
print("wrote", out, "from", len(srcs))
