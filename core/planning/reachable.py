"""The robot's reach inside the planner: which candidate views the arm can hold, and how.

f0 and g_k score candidate views by what they are predicted to measure; :func:`pick` takes the
best one the arm reaches, as the arm would hold it. A roll about the view axis moves the
projector to another side of the camera, so a view reached only rolled is re-predicted rolled.
:class:`ReachTest` answers reach once per pose, from the arm's own IK seeds only (so an answer
never depends on which views were asked before), and keeps the time it took.
"""

from __future__ import annotations

import time

import numpy as np

from core.robot import Reach, RobotSettings, reach
from core.viewpoint import Viewpoint, rolled

KEEP_SHARE = 0.5  # a rolled view must keep this share of what the unrolled one would measure


class ReachTest:
    """The arm's reach of views in one cell: ``test(view)`` is the view as the arm holds it
    (rolled where it must be) or None.

    Parameters
    ----------
    settings : RobotSettings
    mesh : trimesh.Trimesh or None
        The placed part, for the collision checks of sensor and links.
    table_z : float or None
        The table top (mm), for the same checks.
    """

    def __init__(self, settings: RobotSettings | None = None, mesh=None,
                 table_z: float | None = None):
        self.settings = settings or RobotSettings()
        self.mesh, self.table_z = mesh, table_z
        self._cache: dict = {}
        self._held: dict = {}
        self.time_s = 0.0
        self.calls = 0

    def answers(self) -> tuple[dict, dict]:
        """Copies of what this test has answered, for :meth:`adopt` by another test of the
        same arm and cell (an answer never depends on which views were asked before)."""
        return dict(self._cache), dict(self._held)

    def adopt(self, cache: dict, held: dict) -> None:
        """Take :meth:`answers` of a test of the same arm and cell as answered (copied)."""
        self._cache.update(cache)
        self._held.update(held)

    @staticmethod
    def key(view: Viewpoint) -> tuple:
        return tuple(np.round(np.concatenate([view.position, view.direction, view.up]), 9))

    def reach(self, view: Viewpoint, rolls: bool = False) -> Reach:
        """:func:`core.robot.reach` of ``view`` in this cell, computed once per pose."""
        key = (self.key(view), rolls)
        if key not in self._cache:
            start = time.perf_counter()
            result = reach(view, self.settings, self.mesh, self.table_z, rolls=rolls)
            self._cache[key] = result
            self.time_s += time.perf_counter() - start
            self.calls += 1
        return self._cache[key]

    def __call__(self, view: Viewpoint) -> Viewpoint | None:
        """The view as the arm holds it: itself, or rolled about its axis, or None. The roll
        is cached per pose; the view returned is always ``view``'s own (its k, cause, shots)."""
        key = self.key(view)
        if key not in self._held:
            result = self.reach(view, rolls=True)
            self._held[key] = result.roll_deg if result.reachable else None
            if result.reachable:
                # the rolled pose is reached at roll 0 with the same joints
                self._cache[(self.key(rolled(view, result.roll_deg)), False)] = Reach(
                    reachable=True, joints_deg=result.joints_deg,
                    solutions_deg=result.solutions_deg, roll_deg=0.0,
                    margin_deg=result.margin_deg, reason="ok")
        roll = self._held[key]
        return None if roll is None else rolled(view, roll)


def pick(scored, test=None, share=None, require: bool = True) -> Viewpoint | None:
    """The best candidate view the arm reaches, as it holds it: "best reachable, else best".

    Parameters
    ----------
    scored : list of (float, Viewpoint)
        Candidates with their predicted share of the target measured (> 0 to count).
    test : callable, optional
        ``test(view) -> Viewpoint | None`` (a :class:`ReachTest`); None: all reachable.
    share : callable, optional
        ``share(view) -> float``, to re-predict a view the arm holds rolled; it is kept when it
        still measures KEEP_SHARE of what the unrolled view would.
    require : bool
        True: None when the arm reaches no candidate (``loop.require_reach``); False: then the
        best candidate all the same (a sensor-only study).
    """
    ranked = sorted((c for c in scored if c[0] > 0), key=lambda c: -c[0])
    if test is None:
        return ranked[0][1] if ranked else None
    for value, view in ranked:  # best first; most are settled by the first few
        held = test(view)
        if held is None:
            continue
        if held is not view and share is not None and share(held) < KEEP_SHARE * value:
            continue
        return held
    return None if require or not ranked else ranked[0][1]
