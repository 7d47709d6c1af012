"""Import brax's MuJoCo dependency with its stdout chatter sent to stderr.

``mujoco.mjx.warp`` prints "Failed to import warp: ..." on STDOUT when the optional NVIDIA
warp package is absent (always, on a CPU machine), which would corrupt machine-readable
output such as ``aster-jax train --print-config | jq``. Imported by the modules that import
brax, before brax."""

import contextlib
import sys

with contextlib.redirect_stdout(sys.stderr):
    try:
        import mujoco.mjx.warp  # noqa: F401
    except Exception:  # noqa: BLE001 - brax reports its own import errors later
        pass
