"""avg_ckpt.py RUN OUT STEP...: the mean of the policy weights of RUN's checkpoints STEP..., saved to OUT with RUN's config.json."""
import shutil, sys
from pathlib import Path
import jax, jax.numpy as jnp
from aster_jax import train as T
run, out, steps = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3:]
pols = [T.load_policy(run / "checkpoints" / s) for s in steps]
mean = jax.tree_util.tree_map(lambda *xs: jnp.mean(jnp.stack([jnp.asarray(x) for x in xs]), axis=0), *[p.params for p in pols])
out.mkdir(parents=True, exist_ok=True)
T.save_policy(out / "policy", pols[0].network, mean)
shutil.copyfile(run / "config.json", out / "config.json")
print("wrote", out)
