"""A TF-like buffer of stamped transforms: a tree of frames, time interpolation, static transforms, bounded history.

Every frame has at most one parent. An edge parent -> child is either static (time-independent, e.g. base_link ->
cam_front from /tf_static) or dynamic (a time series, e.g. map -> base_link from /tf or /odom). ``lookup`` composes
the edges between two frames through their nearest common ancestor, interpolating every dynamic edge at the
requested stamp: translation linearly, rotation by slerp, between the two bracketing samples.

Time going backwards (a looping bag, a restarted player): a dynamic sample older than the newest sample of its edge
raises ``TimeJumpError``; the caller decides, typically by calling ``clear()`` (which keeps the static transforms) and
adding the sample again. Out-of-order samples are never merged silently, so a loop cannot mix two passes' poses.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from collections.abc import Iterable
from typing import NamedTuple

import numpy as np

from selfsup_motion_ros.core.geometry import invert_se3, rotation_to_quat, se3_from_quat
from selfsup_motion_ros.core.types import NS_PER_S


class TransformLookupError(ValueError):
    """A transform cannot be looked up."""


class ExtrapolationError(TransformLookupError):
    """The requested stamp lies outside the buffered range of a dynamic edge."""


class ConnectivityError(TransformLookupError):
    """A frame is unknown or the two frames are in different trees."""


class TimeJumpError(ValueError):
    """A dynamic transform is older than the newest one of its edge (time went backwards)."""


class StampedTransform(NamedTuple):
    """One transform of a frame tree: ``T_parent_child`` (4, 4) maps points in ``child_frame`` to ``parent_frame``,
    valid at ``stamp_ns`` (integer nanoseconds; 0 for static transforms)."""

    parent_frame: str
    child_frame: str
    stamp_ns: int
    T_parent_child: np.ndarray


@dataclass
class _Edge:
    """The transforms from one child frame to its parent: one sample if static, a time series if dynamic."""

    parent: str
    static: bool
    stamps: list[int] = field(default_factory=list)
    transforms: list[np.ndarray] = field(default_factory=list)
    translations: list[np.ndarray] = field(default_factory=list)
    quats: list[np.ndarray] = field(default_factory=list)


# Above this quaternion dot product the rotations are so close that normalised lerp equals slerp numerically.
_SLERP_LINEAR_DOT = 1.0 - 1e-9


def _slerp(q0: np.ndarray, q1: np.ndarray, alpha: float) -> np.ndarray:
    """Unit quaternion (x, y, z, w) a fraction ``alpha`` in [0, 1] of the shortest arc from q0 to q1.

    Written out rather than scipy's ``Slerp``: every interpolated lookup slerps once, and ``Slerp`` of two
    rotations costs 100-200 us a call against 5.5 us here (scipy 1.17, this module's two-sample case)."""
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # q and -q are the same rotation; take the short way round
        q1, dot = -q1, -dot
    if dot > _SLERP_LINEAR_DOT:
        q = q0 + alpha * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1.0 - alpha) * theta) * q0 + np.sin(alpha * theta) * q1) / np.sin(theta)


def _validated(T: np.ndarray, parent: str, child: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"transform {parent} -> {child} must be a finite (4, 4) matrix, got {T.tolist()}")
    return T.copy()


class PoseBuffer:
    """Stamped transforms of a frame tree with interpolated lookups.

    Args:
        history_s: how long dynamic transforms are kept [s], counted back from the newest sample of each edge;
            older samples are pruned on every add.
    """

    def __init__(self, *, history_s: float = 10.0) -> None:
        if not history_s > 0:
            raise ValueError(f"history_s must be positive, got {history_s}")
        self._history_ns = int(round(history_s * NS_PER_S))
        self._edges: dict[str, _Edge] = {}  # child frame -> edge to its parent

    def _edge_for(self, parent: str, child: str, *, static: bool) -> _Edge:
        """The edge child -> parent, created if new; rejects reparenting, static/dynamic mixing and cycles."""
        if parent == child:
            raise ValueError(f"transform from frame {child!r} to itself")
        edge = self._edges.get(child)
        if edge is None:
            if child in self._ancestors(parent):
                raise ValueError(f"transform {parent} -> {child} would close a cycle ({child!r} is an ancestor of "
                                 f"{parent!r})")
            edge = self._edges[child] = _Edge(parent=parent, static=static)
        elif edge.parent != parent:
            raise ValueError(f"frame {child!r} already has parent {edge.parent!r}, cannot also have {parent!r}")
        elif edge.static != static:
            kind = "static" if edge.static else "dynamic"
            raise ValueError(f"transform {parent} -> {child} is already {kind}, cannot add it as the other kind")
        return edge

    def add(self, parent_frame: str, child_frame: str, stamp_ns: int, T_parent_child: np.ndarray) -> None:
        """Add a dynamic transform (4, 4) ``T_parent_child`` valid at ``stamp_ns``.

        A sample at the same stamp as the newest one replaces it.

        Raises:
            TimeJumpError: if ``stamp_ns`` is older than the edge's newest sample (see the module docstring).
            ValueError: on a non-(4, 4) or non-finite matrix, a second parent, or a cycle.
        """
        T = _validated(T_parent_child, parent_frame, child_frame)
        edge = self._edge_for(parent_frame, child_frame, static=False)
        stamp_ns = int(stamp_ns)
        if edge.stamps and stamp_ns < edge.stamps[-1]:
            raise TimeJumpError(f"transform {parent_frame} -> {child_frame} at {stamp_ns} ns is older than the newest "
                                f"one at {edge.stamps[-1]} ns; call clear() after a time jump (e.g. a looping bag)")
        if edge.stamps and stamp_ns == edge.stamps[-1]:
            for series in (edge.stamps, edge.transforms, edge.translations, edge.quats):
                series.pop()
        edge.stamps.append(stamp_ns)
        edge.transforms.append(T)
        edge.translations.append(T[:3, 3].copy())
        edge.quats.append(rotation_to_quat(T[:3, :3]))
        self._prune(edge)

    def add_static(self, parent_frame: str, child_frame: str, T_parent_child: np.ndarray) -> None:
        """Add (or replace) a static transform (4, 4) ``T_parent_child``, valid at every stamp."""
        T = _validated(T_parent_child, parent_frame, child_frame)
        edge = self._edge_for(parent_frame, child_frame, static=True)
        edge.stamps, edge.transforms = [0], [T]

    def add_transforms(self, transforms: Iterable[StampedTransform], *, static: bool = False) -> None:
        """Add many transforms (e.g. one TFMessage); ``static`` for /tf_static, whose stamps are then ignored."""
        for tf in transforms:
            if static:
                self.add_static(tf.parent_frame, tf.child_frame, tf.T_parent_child)
            else:
                self.add(tf.parent_frame, tf.child_frame, tf.stamp_ns, tf.T_parent_child)

    def _prune(self, edge: _Edge) -> None:
        cut = bisect.bisect_left(edge.stamps, edge.stamps[-1] - self._history_ns)
        if cut:
            for series in (edge.stamps, edge.transforms, edge.translations, edge.quats):
                del series[:cut]

    def clear(self) -> None:
        """Forget every dynamic transform; static ones stay (they hold at all times, and /tf_static is often
        published only once at the start of a bag)."""
        self._edges = {child: edge for child, edge in self._edges.items() if edge.static}

    def time_range(self, parent_frame: str, child_frame: str) -> tuple[int, int]:
        """(oldest, newest) stamp [ns] buffered for the dynamic edge parent -> child.

        Raises:
            ConnectivityError: if there is no dynamic edge parent -> child.
        """
        edge = self._edges.get(child_frame)
        if edge is None or edge.static or edge.parent != parent_frame:
            raise ConnectivityError(f"no dynamic transform {parent_frame} -> {child_frame} in the buffer")
        return edge.stamps[0], edge.stamps[-1]

    def _ancestors(self, frame: str) -> list[str]:
        """[frame, parent, grandparent, ..., root]."""
        chain = [frame]
        while chain[-1] in self._edges:
            chain.append(self._edges[chain[-1]].parent)
        return chain

    def _known(self, frame: str) -> bool:
        return frame in self._edges or any(edge.parent == frame for edge in self._edges.values())

    def _edge_at(self, child: str, stamp_ns: int) -> np.ndarray:
        """T_parent_child of ``child``'s edge at ``stamp_ns``: exact sample, or interpolated between the bracketing
        two."""
        edge = self._edges[child]
        if edge.static:
            return edge.transforms[0]
        stamps = edge.stamps
        if not stamps[0] <= stamp_ns <= stamps[-1]:
            raise ExtrapolationError(
                f"lookup of {edge.parent} -> {child} at {stamp_ns} ns is outside the buffered range "
                f"[{stamps[0]}, {stamps[-1]}] ns ({len(stamps)} transforms)")
        i = bisect.bisect_left(stamps, stamp_ns)
        if stamps[i] == stamp_ns:
            return edge.transforms[i]
        alpha = (stamp_ns - stamps[i - 1]) / (stamps[i] - stamps[i - 1])
        translation = (1.0 - alpha) * edge.translations[i - 1] + alpha * edge.translations[i]
        return se3_from_quat(_slerp(edge.quats[i - 1], edge.quats[i], alpha), translation)

    def _to_ancestor(self, frame: str, ancestor: str, stamp_ns: int) -> np.ndarray:
        """T_ancestor_frame at ``stamp_ns``, composing the edges on the way up."""
        T = np.eye(4)
        while frame != ancestor:
            T = self._edge_at(frame, stamp_ns) @ T
            frame = self._edges[frame].parent
        return T

    def lookup(self, target_frame: str, source_frame: str, stamp_ns: int) -> np.ndarray:
        """(4, 4) ``T_target_source`` at ``stamp_ns`` [ns]: maps points in ``source_frame`` into ``target_frame``.

        Raises:
            ExtrapolationError: if a dynamic edge on the path has no samples bracketing ``stamp_ns`` (the message
                names the edge and its buffered range).
            ConnectivityError: if a frame is unknown or the frames are not connected.
        """
        if target_frame == source_frame:
            return np.eye(4)
        for frame in (target_frame, source_frame):
            if not self._known(frame):
                known = sorted(set(self._edges) | {e.parent for e in self._edges.values()})
                raise ConnectivityError(f"unknown frame {frame!r} (known frames: {known})")
        target_chain, source_chain = self._ancestors(target_frame), self._ancestors(source_frame)
        target_set = set(target_chain)
        common = next((f for f in source_chain if f in target_set), None)
        if common is None:
            raise ConnectivityError(f"frames {target_frame!r} (tree root {target_chain[-1]!r}) and {source_frame!r} "
                                    f"(tree root {source_chain[-1]!r}) are not connected")
        stamp_ns = int(stamp_ns)
        T_common_source = self._to_ancestor(source_frame, common, stamp_ns)
        T_common_target = self._to_ancestor(target_frame, common, stamp_ns)
        return invert_se3(T_common_target) @ T_common_source

    def can_transform(self, target_frame: str, source_frame: str, stamp_ns: int) -> bool:
        """Whether ``lookup(target_frame, source_frame, stamp_ns)`` would succeed."""
        try:
            self.lookup(target_frame, source_frame, stamp_ns)
        except TransformLookupError:
            return False
        return True
