"""What the planner knows and never changes while it plans: one frozen record for f0, g_k, the
predicted coverage and the measurable surface.

TC, the sensor and the nominal material decide what a view is predicted to measure
(:func:`~core.planning.coverage.measurable_many`); the reach test and ``require_reach`` decide
which views the cell can take (:func:`~core.planning.reachable.pick`). None of it is the
world's truth: the material is the one the planner is told.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

from core.model.constraints import TaskConstraints
from core.planning.reachable import pick
from core.model.reflectance import PhongMaterial
from core.model.sensor import Sensor, SensorConfig, build_sensor
from core.model.viewpoint import Viewpoint


@dataclasses.dataclass(frozen=True)
class PlanContext:
    """The planner's fixed context.

    Attributes
    ----------
    tc : TaskConstraints
    sensor : SensorConfig
    device : Sensor
        The instrument built from ``tc`` and ``sensor`` once (its pinholes, rays, lens and
        noise model; not an argument: :func:`~core.model.sensor.build_sensor`).
    material : PhongMaterial
        The nominal surface every prediction assumes.
    reach_test : callable, optional
        ``reach_test(view) -> Viewpoint | None``: the arm's hold of a view, maybe rolled
        (:class:`~core.planning.reachable.ReachTest`); None treats every view as held.
    require_reach : bool
        A target whose views the arm holds none of gets no view (``loop.require_reach``);
        without it, the best view all the same (a sensor-only study).

    Examples
    --------
    >>> ctx = PlanContext(TaskConstraints())
    >>> ctx.reach_test is None and ctx.material == PhongMaterial()
    True
    >>> ctx.device.camera.width == ctx.tc.resolution_px[0]
    True
    """

    tc: TaskConstraints = dataclasses.field(default_factory=TaskConstraints)
    sensor: SensorConfig = dataclasses.field(default_factory=SensorConfig)
    material: PhongMaterial = dataclasses.field(default_factory=PhongMaterial)
    reach_test: Callable[[Viewpoint], Viewpoint | None] | None = None
    require_reach: bool = False
    device: Sensor = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "device", build_sensor(self.tc, self.sensor))

    def pick(self, scored, share=None, require: bool | None = None) -> Viewpoint | None:
        """The best of ``scored`` (float, Viewpoint) pairs the arm holds, as it holds it
        (:func:`~core.planning.reachable.pick` with this context's reach test; ``require``
        defaults to ``require_reach``)."""
        return pick(scored, self.reach_test, share,
                    self.require_reach if require is None else require)
