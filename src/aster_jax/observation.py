"""The policy's observation: ONE layout that the env builds from and the exporter describes.

Each ``Block`` of ``layout(cfg)`` names a quantity, its size, frame, unit, scale and
definition, and computes its value from the system's ``Quantities``; ``observe`` concatenates
the blocks in order (turned into the heading frame where asked, divided by their scale), and
``export.py`` writes the same blocks into the flight computer's sidecar. A new input is one
more ``Block`` here, so it cannot exist in one place and not the other.

Observation (37,) of the paper (SPEC §5; matrices flattened row-major, ``R.reshape(9)``)::

    [0:3]   dx_q1 / k_q      quadrotor -> current waypoint
    [3:6]   dx_q2 / k_q      quadrotor -> next waypoint
    [6:9]   v_q / k_v
    [9:18]  vec(R_B^T)       R_B^T = (R_T^W)^T R_B^W of the current waypoint
    [18:21] x_l^B / k_l      payload in the body frame
    [21:24] v_l / k_v
    [24:33] vec(R_T^W)       current waypoint frame
    [33:37] a_prev           the previous (clipped) action, in [-1, 1]
    [37]    (z_q - z_floor) / k_q[2]   only with ``ObservationConfig.height`` (not in the paper)

``ObservationConfig.frame = "heading"`` (not in the paper): the world vectors (dx_q1, dx_q2,
v_q, v_l) enter as ``H^T v`` and R_T^W as ``H^T R_T^W``, with ``H = heading_frame(R_T^W) =
rot_z(psi)`` at the current waypoint's heading, so the observation does not change when the
whole scene turns about z_W.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Callable, NamedTuple, Optional

import numpy as np

from aster_jax.validate import check, floats, vector

if TYPE_CHECKING:  # no jax at import: the config tree (config.py) imports this module
    import jax

FRAMES = ("world", "heading")
VEC_ORDER = "row-major: [M00, M01, M02, M10, M11, M12, M20, M21, M22], M[i][j] = row i, column j"
HEADING = ("H = rot_z(psi): the world frame turned about z_W to the heading psi of the current waypoint's "
           "x_T (its horizontal part), env.obs.frame = 'heading'")


@dataclasses.dataclass(frozen=True)
class ObservationConfig:
    """What the policy observes and how it is scaled (paper Table I, SPEC §5)."""

    k_q: tuple = (4.0, 4.0, 3.0)
    """m, per-axis scale of the waypoint offsets dx_q1, dx_q2 (Table I)."""
    k_v: tuple = (5.0, 5.0, 5.0)
    """m/s, per-axis scale of v_q and v_l (Table I)."""
    k_l: tuple = (0.5, 0.5, 0.5)
    """m, per-axis scale of x_l^B (Table I)."""
    frame: str = "world"
    """frame of the world vectors and of R_T^W: ``"world"`` (the paper's) or ``"heading"`` (not
    in the paper; the world frame turned about z_W to the current waypoint's heading, so the
    policy need not learn each manoeuvre once per gate heading). Still 37 values."""
    height: bool = False
    """append the quadrotor's height above the workspace floor, ``(z_q - z_floor) / k_q[2]``
    (not in the paper; 38 values): the paper's observation holds only relative vectors, so a
    policy cannot tell a gate 0.5 m above the floor, where the hanging payload clears it by
    0.1 m, from one at 3 m. ``init_policy`` from a 37-value policy starts with zero weights on
    it (``networks.widen_observation``)."""
    reveal_distance: Optional[float] = None
    """m (not in the paper; None: off): an inverted current waypoint is observed as the
    upright waypoint of the same heading, ``R_T^W rot_x(pi)`` in both rotation blocks, while
    it is farther than this (3-D) and the body is upright (``z_B . z_W > 0``); within it, or
    once the body has turned over, its real frame. The traversal test and the reward keep the
    real frame. From-scratch policies follow the current waypoint's attitude as soon as they
    see it and roll at once after an upright gate, far from the inverted one; revealed late,
    the gate is met where a roll reaches it (``results/screening.md``). Still 37 values."""

    def __post_init__(self):
        for name in ("k_q", "k_v", "k_l"):
            object.__setattr__(self, name, floats(getattr(self, name)))
            check(vector(getattr(self, name), 3, positive=True), name, "expected 3 finite numbers > 0",
                  getattr(self, name))
        check(self.frame in FRAMES, "frame", f"must be one of {FRAMES}", self.frame)
        check(isinstance(self.height, (bool, np.bool_)), "height", "must be true or false", self.height)
        d = self.reveal_distance
        check(d is None or (isinstance(d, (int, float)) and not isinstance(d, bool) and np.isfinite(d) and d > 0),
              "reveal_distance", "must be None (off) or a distance > 0 in metres", d)

    @property
    def size(self) -> int:
        return sum(b.size for b in layout(self))

    @property
    def prefixes(self) -> tuple:
        """The sizes at which this observation's blocks beyond the paper's end (37, then 38
        with the height): a policy for one of them sees the first values of this one as its own."""
        sizes = [sum(b.size for b in PAPER_BLOCKS)]
        for b in layout(self)[len(PAPER_BLOCKS):]:
            sizes.append(sizes[-1] + b.size)
        return tuple(sizes)


class Quantities(NamedTuple):
    """What the observation is computed from (one system, world frame)."""

    x_q: jax.Array  # (3,) m
    v_q: jax.Array  # (3,) m/s
    R_B: jax.Array  # (3, 3) R_B^W
    x_l: jax.Array  # (3,) m
    v_l: jax.Array  # (3,) m/s
    wp_pos: jax.Array  # (2, 3) m, current and next waypoint
    wp_rot: jax.Array  # (2, 3, 3) R_T^W of the current and next waypoint
    a_prev: jax.Array  # (4,) the previous action
    z_floor: float  # m, the workspace floor (workspace_lo[2])


@dataclasses.dataclass(frozen=True)
class Block:
    """One block of the observation: ``value(q)`` is its physical value in ``frame``."""

    name: str
    size: int
    frame: str  # "W" world, "B" body, "T<-B" / "W<-T" rotations, "-" none
    unit: str
    scale: Optional[str]  # "k_q", "k_v", "k_l", "k_z" (= k_q[2]) or None (unscaled)
    definition: str
    value: Callable[[Quantities], jax.Array]

    @property
    def turns(self) -> bool:
        """Expressed in the heading frame with ``frame = "heading"``: world vectors and
        world-from-gate rotations (a height, size 1, is the same in W and H)."""
        return (self.frame == "W" and self.size > 1) or self.frame.startswith("W<-")

    def described(self, obs_frame: str) -> "Block":
        """This block as the sidecar describes it in ``obs_frame``."""
        if obs_frame != "heading" or not self.turns:
            return self
        if self.frame == "W":
            return dataclasses.replace(self, frame="H", definition=f"H^T ({self.definition}); {HEADING}")
        return dataclasses.replace(self, frame="H" + self.frame[1:],
                                   definition=f"H^T {self.name} ({self.definition}); {HEADING}")


PAPER_BLOCKS = (
    Block("dx_q1", 3, "W", "m", "k_q", "x_wp1 - x_q: quadrotor to the current waypoint (wp1, the next one to pass)",
          lambda q: q.wp_pos[0] - q.x_q),
    Block("dx_q2", 3, "W", "m", "k_q", "x_wp2 - x_q: quadrotor to the waypoint after it", lambda q: q.wp_pos[1] - q.x_q),
    Block("v_q", 3, "W", "m/s", "k_v", "quadrotor velocity", lambda q: q.v_q),
    Block("R_B^T", 9, "T<-B", "1", None, "vec((R_T^W)^T R_B^W), " + VEC_ORDER, lambda q: q.wp_rot[0].T @ q.R_B),
    Block("x_l^B", 3, "B", "m", "k_l", "R_B^W^T (x_l - x_q): payload relative to the quadrotor, body frame",
          lambda q: q.R_B.T @ (q.x_l - q.x_q)),
    Block("v_l", 3, "W", "m/s", "k_v", "payload velocity", lambda q: q.v_l),
    Block("R_T^W", 9, "W<-T", "1", None, "vec(R_T^W) of the current waypoint (wp1), " + VEC_ORDER, lambda q: q.wp_rot[0]),
    Block("a_prev", 4, "-", "1", None, "the normalised action sent at the previous control step", lambda q: q.a_prev),
)
HEIGHT_BLOCK = Block("h_q", 1, "W", "m", "k_z",
                     "z_q - workspace_lo[2]: quadrotor height above the workspace floor (env.obs.height; "
                     "k_z = k_q[2])", lambda q: q.x_q[2:3] - q.z_floor)


def layout(cfg: ObservationConfig) -> tuple[Block, ...]:
    """The blocks of ``cfg``'s observation, in order."""
    return PAPER_BLOCKS + ((HEIGHT_BLOCK,) if cfg.height else ())


def scale_values(cfg: ObservationConfig, key: Optional[str], size: int) -> tuple:
    """The divisor of a block: its ``k`` (``k_z = k_q[2]``), or ones for an unscaled block."""
    if key is None:
        return (1.0,) * size
    return (cfg.k_q[2],) if key == "k_z" else getattr(cfg, key)


def scales(cfg: ObservationConfig) -> np.ndarray:
    """``(size,)`` float32: env observation = physical value (in its frame) / this."""
    return np.concatenate([np.asarray(scale_values(cfg, b.scale, b.size), np.float32) for b in layout(cfg)])


def index(cfg: ObservationConfig, name: str) -> int:
    """The first index of block ``name`` in ``cfg``'s observation."""
    start = 0
    for b in layout(cfg):
        if b.name == name:
            return start
        start += b.size
    raise KeyError(name)


def heading_frame(wp_rot: jax.Array) -> jax.Array:
    """``rot_z(psi)`` (3, 3), psi the heading of the waypoint's ``x_T`` projected on the
    horizontal plane; psi = 0 if ``x_T`` is vertical."""
    import jax.numpy as jnp  # here, not at the top: the config tree imports this module without jax

    from aster_jax import so3

    x_t = wp_rot[:, 0]
    return so3.rot_z(jnp.arctan2(x_t[1], x_t[0]))


REVEAL_RULE = ("while the current waypoint is inverted (R_T^W[2][2] < 0), farther than reveal_distance (3-D, "
               "|x_wp1 - x_q|) and the body upright (R_B^W[2][2] > 0), every block uses R_T^W rot_x(pi) "
               "(R_T^W with its columns 1 and 2 negated: the upright waypoint of the same heading) for the "
               "current waypoint's frame, the heading frame H included (x_T is the same); otherwise R_T^W")


def shown_frames(cfg: ObservationConfig, q: Quantities) -> jax.Array:
    """``(2, 3, 3)``: the waypoint frames the policy observes (``reveal_distance``'s rule;
    the real ones without it)."""
    if cfg.reveal_distance is None:  # static
        return q.wp_rot
    import jax.numpy as jnp
    R = q.wp_rot[0]
    hide = (R[2, 2] < 0.0) & (q.R_B[2, 2] > 0.0) & (jnp.linalg.norm(q.wp_pos[0] - q.x_q) > cfg.reveal_distance)
    upright = R * jnp.array([1.0, -1.0, -1.0], R.dtype)  # R rot_x(pi): columns 1, 2 negated
    return q.wp_rot.at[0].set(jnp.where(hide, upright, R))


def observe(cfg: ObservationConfig, q: Quantities) -> jax.Array:
    """The scaled observation ``(cfg.size,)``; NaN -> 0, +-inf -> +-1e3."""
    import jax.numpy as jnp
    q = q._replace(wp_rot=shown_frames(cfg, q))
    H_T = heading_frame(q.wp_rot[0]).T if cfg.frame == "heading" else None
    parts = []
    for b in layout(cfg):  # static
        v = b.value(q)
        if H_T is not None and b.turns:
            v = H_T @ v
        v = v.reshape(b.size)
        if b.scale is not None:
            k = jnp.asarray(getattr(cfg, "k_q" if b.scale == "k_z" else b.scale), jnp.float32)
            v = v / (k[2] if b.scale == "k_z" else k)
        parts.append(v)
    return jnp.nan_to_num(jnp.concatenate(parts), nan=0.0, posinf=1e3, neginf=-1e3)
