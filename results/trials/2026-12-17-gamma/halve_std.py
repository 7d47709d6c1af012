"""One-off (thirteenth session; no test): a copy of a saved policy whose exploration noise is
smaller. The scale half of the policy head's output bias is set so that softplus(bias) halves;
the mean action, and so the deterministic policy, is unchanged. The pre-tanh std of the
Gaussian is state-dependent (softplus of the head's output + 0.001), so it falls by less
than half where the weights dominate (P15's thrust std: 1.03 -> 0.66 on 512 reset states).

Usage: python halve_std.py RUN_OR_POLICY OUT_RUN_DIR   (writes OUT_RUN_DIR/policy)
"""
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

from aster_jax import train

pol = train.load_policy(sys.argv[1])
p, a = pol.params, pol.network.action_size
out_layer = p.policy["params"]["out"]
bias = jnp.asarray(out_layer["bias"])
bias = bias.at[a:].set(jnp.log(jnp.expm1(jax.nn.softplus(bias[a:]) / 2.0)))
p = p.replace(policy={"params": {**p.policy["params"], "out": {**out_layer, "bias": bias}}})
train.save_policy(Path(sys.argv[2]) / "policy", pol.network, p)
print("wrote", Path(sys.argv[2]) / "policy")
