"""Waypoint tracks: the paper's named tracks, random tracks, and their JSON files.

Owns what a track is (a sequence of waypoints, each a position and a target frame
``R_T^W``) and how tracks are read from and written to JSON; random tracks come from the
sampler (``sampler.py``). It must not know about rewards, policies or the dynamics.

Waypoint frame (docs/CONTRACTS.md): ``rot[:, 2]`` (``z_T``) is the required thrust axis
(``+z_W`` upright, ``-z_W`` inverted), ``rot[:, 0]`` (``x_T``) the direction of passage.
Upright with yaw psi: ``rot_z(psi)``; inverted: ``rot_z(psi) @ rot_x(pi)`` (``x_T`` keeps
the heading psi, ``z_T`` points down).

JSON track file (copy one of ``src/aster_jax/tracks/*.json`` and edit it)::

    {
      "name": "ribbon",                      # optional, default: file stem
      "description": "...",                  # optional, free text
      "reference": {"time_s": 1.61, ...},     # optional, free (paper figures)
      "notes": "...",                        # optional, free text (design notes)
      "time_limit_s": 6.0,                   # optional, episode time limit when flown
      "start": {"type": "hover", "pos": [0, 0, 1.5], "yaw_deg": 0},   # optional
      "waypoints": [
        {"pos": [1.2, 0.0, 1.5], "inverted": false, "yaw_deg": 0.0},
        {"pos": [2.4, 0.6, 2.0], "rot": [[...], [...], [...]]},       # full R_T^W
        ...
      ]
    }

Waypoint fields: ``pos`` (3 numbers, m, world) is required; then either ``inverted``
(bool, default false) and ``yaw_deg`` (heading of ``x_T`` in degrees, default: the
horizontal direction from the previous point, i.e. the start or the previous waypoint), or
``rot`` (a 3x3 rotation matrix, rows, ``R_T^W``). ``label`` is an optional free string.
Start: ``type`` ``"hover"`` (upright, at rest, payload below; ``pos`` default 1 m behind the
first waypoint along ``-x_T`` at its height, ``yaw_deg`` default the first waypoint's
heading; when flown it is raised if need be so that the payload hangs 0.2 m above the
workspace floor, ``env.hover_start``) or ``"hdss"`` (an HDSS seed for the first waypoint). A malformed file raises
``TrackFileError`` naming the file, the waypoint and the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from aster_jax.sampler import SamplerConfig, sample_waypoints, waypoint_rot

TRACK_DIR = Path(__file__).resolve().parent / "tracks"
from aster_jax.catalog import NAMED_TRACKS  # noqa: E402 (the names, in a module the CLI imports cheaply)

# The workspace of the paper (Table I; config.EpisodeConfig's defaults).
DEFAULT_WORKSPACE_LO = (-8.0, -8.0, 0.1)
DEFAULT_WORKSPACE_HI = (8.0, 8.0, 8.0)


class TrackFileError(ValueError):
    """A track file (or track dictionary) that cannot be used; the message names the file,
    the waypoint and the field."""


# ----------------------------------------------------------------------------- tracks


@struct.dataclass
class TrackArrays:
    """A track as arrays, for the compiled program (N waypoints, static N)."""

    pos: jax.Array  # (N, 3) m, world, waypoint positions
    rot: jax.Array  # (N, 3, 3) R_T^W of each waypoint
    start_pos: jax.Array  # (3,) m, hover start position
    start_yaw: jax.Array  # () rad, hover start heading
    start_hdss: jax.Array  # () bool, start from an HDSS seed for waypoint 0 instead of hover
    time_limit: jax.Array  # () s, episode time limit when this track is flown


@dataclasses.dataclass(frozen=True)
class Track:
    """A waypoint track (host side, numpy). ``arrays()`` gives the jit-side ``TrackArrays``."""

    name: str
    pos: np.ndarray  # (N, 3) m
    rot: np.ndarray  # (N, 3, 3) R_T^W
    start_type: str = "hover"  # "hover" or "hdss"
    start_pos: np.ndarray | None = None  # (3,) m; None: 1 m behind waypoint 0
    start_yaw: float | None = None  # rad; None: heading of waypoint 0
    time_limit_s: float = 15.0
    description: str = ""
    reference: dict = dataclasses.field(default_factory=dict)
    labels: tuple = ()
    source: str = ""

    @property
    def n_waypoints(self) -> int:
        return int(self.pos.shape[0])

    @property
    def inverted(self) -> np.ndarray:
        """(N,) bool, True for inverted waypoints."""
        return self.rot[:, 2, 2] < 0.0

    def resolved_start(self) -> tuple[np.ndarray, float]:
        """(start position (3,), start yaw) with the documented defaults filled in (the
        position asked for: a hover start is flown from ``env.hover_start``, which raises it
        where the payload would hang less than 0.2 m above the floor)."""
        x_t = self.rot[0][:, 0]
        heading = np.array([x_t[0], x_t[1], 0.0])
        n = np.linalg.norm(heading)
        heading = heading / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])
        pos = self.pos[0] - 1.0 * heading if self.start_pos is None else np.asarray(self.start_pos, float)
        yaw = math.atan2(heading[1], heading[0]) if self.start_yaw is None else float(self.start_yaw)
        return pos, yaw

    def arrays(self) -> TrackArrays:
        pos, yaw = self.resolved_start()
        f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
        return TrackArrays(
            pos=f32(self.pos), rot=f32(self.rot), start_pos=f32(pos), start_yaw=f32(yaw),
            start_hdss=jnp.asarray(self.start_type == "hdss"), time_limit=f32(self.time_limit_s),
        )

    def path_length(self) -> float:
        """Length (m) of the polyline start -> waypoints (a lower bound of the flown path)."""
        start, _ = self.resolved_start()
        pts = np.concatenate([start[None], self.pos], axis=0)
        return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))

    def check_workspace(self, lo: Sequence[float] = DEFAULT_WORKSPACE_LO, hi: Sequence[float] = DEFAULT_WORKSPACE_HI, margin: float = 0.0) -> None:
        """Raise ``TrackFileError`` if a waypoint or the start lies outside ``[lo, hi]``
        shrunk by ``margin`` (m)."""
        lo = np.asarray(lo, float) + margin
        hi = np.asarray(hi, float) - margin
        where = self.source or self.name
        for i, p in enumerate(self.pos):
            if np.any(p < lo) or np.any(p > hi):
                raise TrackFileError(f"{where}: waypoint {i}: field 'pos' {p.tolist()} lies outside the workspace [{lo.tolist()}, {hi.tolist()}]")
        start, _ = self.resolved_start()
        if np.any(start < lo) or np.any(start > hi):
            raise TrackFileError(f"{where}: start: field 'pos' {start.tolist()} lies outside the workspace [{lo.tolist()}, {hi.tolist()}]")

    def to_dict(self) -> dict:
        """JSON-ready dictionary (waypoints as pos + inverted + yaw_deg when the frame is a
        pure yaw (possibly flipped), else as a full ``rot``)."""
        wps = []
        for i in range(self.n_waypoints):
            R = self.rot[i]
            inv = bool(R[2, 2] < 0)
            yaw = math.atan2(R[1, 0], R[0, 0])
            rebuilt = np.asarray(waypoint_rot(jnp.float32(yaw), inv))
            wp: dict[str, Any] = {"pos": [round(float(v), 4) for v in self.pos[i]]}
            if np.allclose(rebuilt, R, atol=1e-4):
                wp.update(inverted=inv, yaw_deg=round(math.degrees(yaw), 3))
            else:
                wp["rot"] = [[round(float(v), 6) for v in row] for row in R]
            if i < len(self.labels) and self.labels[i]:
                wp["label"] = self.labels[i]
            wps.append(wp)
        start: dict[str, Any] = {"type": self.start_type}
        if self.start_type == "hover":
            pos, yaw = self.resolved_start()
            start.update(pos=[round(float(v), 4) for v in pos], yaw_deg=round(math.degrees(yaw), 3))
        out: dict[str, Any] = {"name": self.name}
        if self.description:
            out["description"] = self.description
        if self.reference:
            out["reference"] = self.reference
        out.update(time_limit_s=self.time_limit_s, start=start, waypoints=wps)
        return out


# ----------------------------------------------------------------------------- JSON


_WP_FIELDS = {"pos", "inverted", "yaw_deg", "rot", "label"}
_TOP_FIELDS = {"name", "description", "reference", "time_limit_s", "start", "waypoints", "notes"}
_START_FIELDS = {"type", "pos", "yaw_deg"}


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _vec3(where: str, field: str, value) -> np.ndarray:
    if not (isinstance(value, (list, tuple)) and len(value) == 3 and all(_number(v) for v in value)):
        raise TrackFileError(f"{where}: field '{field}': expected a list of 3 finite numbers, got {value!r}")
    return np.asarray(value, float)


def _waypoint(wp: Any, where: str, prev) -> tuple:
    """``(pos (3,), rot (3, 3), label)`` of one waypoint object; ``prev``: the point before it
    (the previous waypoint or the start; None), whose direction a waypoint without a yaw faces."""
    if not isinstance(wp, dict):
        raise TrackFileError(f"{where}: expected an object with field 'pos', got {wp!r}")
    bad = set(wp) - _WP_FIELDS
    if bad:
        raise TrackFileError(f"{where}: unknown field(s) {sorted(bad)}; allowed: {sorted(_WP_FIELDS)}")
    if "pos" not in wp:
        raise TrackFileError(f"{where}: field 'pos': missing (required)")
    p = _vec3(where, "pos", wp["pos"])
    if "rot" in wp:
        for f in ("inverted", "yaw_deg"):
            if f in wp:
                raise TrackFileError(f"{where}: field '{f}': give either 'rot' or 'inverted'/'yaw_deg', not both")
        R = wp["rot"]
        ok = isinstance(R, list) and len(R) == 3 and all(isinstance(r, list) and len(r) == 3 and all(_number(v) for v in r) for r in R)
        if not ok:
            raise TrackFileError(f"{where}: field 'rot': expected a 3x3 list of finite numbers (rows), got {R!r}")
        R = np.asarray(R, float)
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0:
            raise TrackFileError(f"{where}: field 'rot': not a rotation matrix (needs R^T R = I and det R = +1)")
    else:
        inv = wp.get("inverted", False)
        if not isinstance(inv, bool):
            raise TrackFileError(f"{where}: field 'inverted': expected true or false, got {inv!r}")
        if "yaw_deg" in wp:
            if not _number(wp["yaw_deg"]):
                raise TrackFileError(f"{where}: field 'yaw_deg': expected a finite number, got {wp['yaw_deg']!r}")
            yaw = math.radians(wp["yaw_deg"])
        else:  # direction of travel from the previous point
            d = p - prev if prev is not None else np.array([1.0, 0.0, 0.0])
            yaw = math.atan2(d[1], d[0]) if np.hypot(d[0], d[1]) > 1e-6 else 0.0
        R = np.asarray(waypoint_rot(jnp.float32(yaw), inv), float)
    label = wp.get("label", "")
    if not isinstance(label, str):
        raise TrackFileError(f"{where}: field 'label': expected a string, got {label!r}")
    return p, R, label


def _start(data: dict, source: str) -> tuple:
    """``(type, pos or None, yaw or None)`` of a track's start object."""
    start = data.get("start", {"type": "hover"})
    if not isinstance(start, dict):
        raise TrackFileError(f"{source}: start: expected an object, got {start!r}")
    bad = set(start) - _START_FIELDS
    if bad:
        raise TrackFileError(f"{source}: start: unknown field(s) {sorted(bad)}; allowed: {sorted(_START_FIELDS)}")
    start_type = start.get("type", "hover")
    if start_type not in ("hover", "hdss"):
        raise TrackFileError(f"{source}: start: field 'type': expected 'hover' or 'hdss', got {start_type!r}")
    start_pos = _vec3(f"{source}: start", "pos", start["pos"]) if "pos" in start else None
    if "yaw_deg" in start and not _number(start["yaw_deg"]):
        raise TrackFileError(f"{source}: start: field 'yaw_deg': expected a finite number, got {start['yaw_deg']!r}")
    start_yaw = math.radians(start["yaw_deg"]) if "yaw_deg" in start else None
    if start_type == "hdss" and start_pos is not None:
        raise TrackFileError(f"{source}: start: field 'pos': not used with type 'hdss' (the seed places the vehicle)")
    return start_type, start_pos, start_yaw


def track_from_dict(data: Any, source: str = "<dict>") -> Track:
    """Build and check a ``Track`` from a JSON-like dictionary (see the module docstring)."""
    if not isinstance(data, dict):
        raise TrackFileError(f"{source}: expected a JSON object at the top level, got {type(data).__name__}")
    unknown = set(data) - _TOP_FIELDS
    if unknown:
        raise TrackFileError(f"{source}: unknown top-level field(s) {sorted(unknown)}; allowed: {sorted(_TOP_FIELDS)}")
    wps = data.get("waypoints")
    if not isinstance(wps, list) or not wps:
        raise TrackFileError(f"{source}: field 'waypoints': expected a non-empty list of waypoints, got {wps!r}")
    start_type, start_pos, start_yaw = _start(data, source)
    limit = data.get("time_limit_s", 15.0)
    if not _number(limit) or limit <= 0:
        raise TrackFileError(f"{source}: field 'time_limit_s': expected a positive number, got {limit!r}")

    pos, rot, labels = [], [], []
    for i, wp in enumerate(wps):
        prev = pos[-1] if pos else start_pos
        p, R, label = _waypoint(wp, f"{source}: waypoint {i}", prev)
        pos.append(p)
        rot.append(R)
        labels.append(label)

    name = data.get("name", Path(source).stem if source != "<dict>" else "track")
    if not isinstance(name, str):
        raise TrackFileError(f"{source}: field 'name': expected a string, got {name!r}")
    return Track(
        name=name, pos=np.stack(pos), rot=np.stack(rot), start_type=start_type, start_pos=start_pos,
        start_yaw=start_yaw, time_limit_s=float(limit), description=str(data.get("description", "")),
        reference=dict(data.get("reference", {})) if isinstance(data.get("reference", {}), dict) else {},
        labels=tuple(labels), source=source,
    )


def load_track(path: str | os.PathLike, workspace_lo: Sequence[float] = DEFAULT_WORKSPACE_LO, workspace_hi: Sequence[float] = DEFAULT_WORKSPACE_HI) -> Track:
    """Read a track JSON file; check its fields and that it fits the workspace."""
    path = str(path)
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except json.JSONDecodeError as e:
        raise TrackFileError(f"{path}: not valid JSON (line {e.lineno}, column {e.colno}): {e.msg}") from None
    track = track_from_dict(data, source=path)
    track.check_workspace(workspace_lo, workspace_hi)
    return track


def save_track(track: Track, path: str | os.PathLike) -> None:
    """Write a track as an editable JSON file (``load_track`` reads it back)."""
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(track.to_dict(), fh, indent=2)
        fh.write("\n")


def named_track(name: str) -> Track:
    """One of the paper's tracks shipped with the package (``NAMED_TRACKS``)."""
    key = name.lower().replace("-", "_").replace(" ", "_")
    if key not in NAMED_TRACKS:
        raise ValueError(f"unknown track {name!r}; named tracks: {list(NAMED_TRACKS)}")
    return load_track(TRACK_DIR / f"{key}.json")


def sampled_track(pos, rot, time_limit_s: float, name: str, workspace_lo=DEFAULT_WORKSPACE_LO,
                  workspace_hi=DEFAULT_WORKSPACE_HI) -> Track:
    """A ``Track`` of sampled waypoints ``pos``, ``rot``: hover start 1 m behind the first
    waypoint (``Track.resolved_start``; an upright approach to an inverted first waypoint is
    fine), kept 0.2 m inside the workspace."""
    track = Track(name=name, pos=np.asarray(pos, float), rot=np.asarray(rot, float), time_limit_s=float(time_limit_s))
    start, _ = track.resolved_start()
    lo, hi = np.asarray(workspace_lo) + 0.2, np.asarray(workspace_hi) - 0.2
    return dataclasses.replace(track, start_pos=np.clip(start, lo, hi))


def random_track(key: jax.Array, n_waypoints: int = 10, sampler: SamplerConfig = SamplerConfig(),
                 time_limit_s: float = 10.0, name: str = "random") -> Track:
    """A track of ``n_waypoints`` from the sampler (SPEC §7; default: the evaluation
    protocol's), hover start 1 m behind the first waypoint."""
    pos, rot = sample_waypoints(key, n_waypoints, sampler)
    return sampled_track(pos, rot, time_limit_s, name)


def stack_tracks(tracks: Sequence[Track]) -> TrackArrays:
    """Stack tracks of equal length into batched ``TrackArrays`` (leading axis = track)."""
    n = {t.n_waypoints for t in tracks}
    if len(n) != 1:
        raise ValueError(f"tracks must have the same number of waypoints to be stacked, got {sorted(n)}")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[t.arrays() for t in tracks])
