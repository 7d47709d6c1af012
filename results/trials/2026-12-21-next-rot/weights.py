"""First-layer weight norms of trial policies on the observation's inputs."""
import sys
import numpy as np
from aster_jax.train import load_policy
print("| policy | median row norm, inputs 0-37 | R_T^W block 24-32 | height 37 | R_T2^W 38-46 (each) |")
print("|---|---:|---:|---:|---|")
for n in sys.argv[1:]:
    k = np.asarray(load_policy(n).params.policy["params"]["hidden_0"]["kernel"])
    r = np.linalg.norm(k, axis=1)
    new = " ".join(f"{v:.3f}" for v in r[38:]) if len(r) > 38 else "-"
    print(f"| {n} | {np.median(r[:38]):.3f} | {r[24:33].mean():.3f} | {r[37]:.3f} | {new} |")
