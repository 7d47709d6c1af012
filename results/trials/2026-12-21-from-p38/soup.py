"""soup.py OUT RUN [RUN ...]: the uniform weight average of policies (same hidden sizes; the
smaller observations widened with zero weights) saved as OUT/policy, with the config of the
first run of the largest observation."""
import json, shutil, sys
from pathlib import Path
import jax, jax.numpy as jnp
from aster_jax import train

out, runs = Path(sys.argv[1]), sys.argv[2:]
pols = [train.load_policy(r) for r in runs]
size = max(p.network.observation_size for p in pols)
first = next(r for r, p in zip(runs, pols) if p.network.observation_size == size)
params = [train.widen_observation(p.params, size) if p.network.observation_size < size else p.params for p in pols]
soup = jax.tree_util.tree_map(lambda *xs: jnp.mean(jnp.stack(xs), 0), *params)
out.mkdir(parents=True, exist_ok=True)
net = next(p.network for p in pols if p.network.observation_size == size)
train.save_policy(out / "policy", net, soup)
src = next(d for d in [Path(first), *Path(first).parents] if (d / "config.json").exists())
shutil.copy(src / "config.json", out / "config.json")
(out / "soup.json").write_text(json.dumps({"runs": runs}, indent=1))
print("soup of", len(runs), "size", size, "config from", first)
