"""One process of tests/test_distributed.py: trains the point-mass task with the library's
host loop (``train.train``), either as one of N processes joined by ``jax.distributed``
(``train.init_distributed``) or alone with the devices it has. Prints ``RESULT {json}``.

    python tests/distributed_worker.py OUT --processes N --id I --port P [--resume] [--calls C]
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("out")
ap.add_argument("--processes", type=int, default=1)
ap.add_argument("--id", type=int, default=0)
ap.add_argument("--port", type=int, default=0)
ap.add_argument("--resume", action="store_true")
ap.add_argument("--calls", type=int, default=2)
ap.add_argument("--cache", default=None)
a = ap.parse_args()

from aster_jax import distributed  # noqa: E402

if a.processes > 1:  # before anything else of aster_jax is imported
    distributed.init(f"127.0.0.1:{a.port}", a.processes, a.id)

from aster_jax import train as T  # noqa: E402

from point_mass import PointMassEnv  # noqa: E402
from point_mass import config as point_mass_config  # noqa: E402

kw = dict(progress=False, tensorboard=False, env=PointMassEnv(), max_calls=a.calls, cache_dir=a.cache)
if a.resume:
    r = T.train(None, resume=a.out, **kw)
else:
    r = T.train(point_mass_config(), a.out, overrides=["ppo.num_envs=64"], **kw)
print("RESULT " + json.dumps({"process": jax.process_index(), "processes": jax.process_count(),
                              "devices": jax.device_count(), "iterations": r.iterations,
                              "loss": r.last_metrics.get("loss/total")}), flush=True)
