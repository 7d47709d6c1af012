"""Import brax's MuJoCo dependency without its chatter.

``mujoco.mjx.warp`` prints "Failed to import warp: ..." and "Failed to import mujoco_warp:
..." on STDOUT when the optional NVIDIA warp package is absent (always, on a CPU machine):
noise on every command, and it would corrupt machine-readable output such as ``aster-jax
train --print-config | jq``. Those two lines are dropped; anything else it prints goes to
stderr. Imported by the modules that import brax, before brax."""

import contextlib
import io
import sys

_NOISE = ("Failed to import warp:", "Failed to import mujoco_warp:")

_out = io.StringIO()
with contextlib.redirect_stdout(_out):
    try:
        import mujoco.mjx.warp  # noqa: F401
    except Exception:  # noqa: BLE001 - brax reports its own import errors later
        pass
for _line in _out.getvalue().splitlines():
    if _line.strip() and not _line.startswith(_NOISE):
        print(_line, file=sys.stderr)
