"""`ApproachPlanner`: the first reachable, collision-free grasp of the ranked candidates, planned once."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import ModelDirectives, ProcessModelDirectives
from pydrake.systems.framework import EventStatus, LeafSystem

from dexdrake import arm
from dexdrake.errors import DexdrakeError
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.objects import get_object
from dexdrake.planning import ApproachPlan, PlannerOptions, PlanningScene, plan_approach


class ApproachPlanner(LeafSystem):
    """Plans pre-grasp, grasp and lift configurations and the iiwa trajectory for ranked grasps, once.

    .. pydrake_system::

        name: ApproachPlanner
        input_ports:
        - grasps
        - iiwa.position_measured
        - body_poses (optional)
        output_ports:
        - plan

    ``grasps`` is an abstract `GraspCandidates` in the world frame (X_WG of the grasp frame, 12 preshape
    joints), best first; ``iiwa.position_measured`` the arm's joint positions (7,), rad; ``body_poses``
    (only when a ``station_plant`` is given) the station plant's body poses (a list of RigidTransform,
    X_WB), used to place the objects of the planning scene where they are. ``plan`` is an abstract
    value: None until the plan is made, then the `dexdrake.planning.ApproachPlan` (its ``success``
    False, with a "no reachable grasp" message, when no candidate worked).

    The plan is made once, by the first periodic event (every ``period`` s) at or after ``plan_time``
    (s), and kept in abstract state: it does not change when the inputs change later. Reading the
    inputs then evaluates the upstream perception and grasp systems once.
    """

    def __init__(self, scene: PlanningScene, options: PlannerOptions | None = None, *, station_plant=None,
                 plan_time: float = 0.0, period: float = 0.01):
        super().__init__()
        options = options or PlannerOptions()
        options.validate()
        self._scene = scene
        self._options = options
        self._plan_time = float(plan_time)
        self.DeclareAbstractInputPort("grasps", AbstractValue.Make(GraspCandidates.empty(frame="world")))
        self.DeclareVectorInputPort("iiwa.position_measured", arm.NUM_JOINTS)
        # Planning-scene free body name -> station plant body index.
        self._station_bodies = {}
        if station_plant is not None:
            for scoped_name in scene.free_body_names:
                model_name, body_name = scoped_name.split("::", 1)
                if not (station_plant.HasModelInstanceNamed(model_name) and station_plant.HasBodyNamed(
                        body_name, station_plant.GetModelInstanceByName(model_name))):
                    raise DexdrakeError(f"ApproachPlanner: the station plant has no body '{scoped_name}' "
                                        "that the planning scene has; build both from the same scenario")
                body = station_plant.GetBodyByName(body_name, station_plant.GetModelInstanceByName(model_name))
                self._station_bodies[scoped_name] = int(body.index())
            self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self._plan_index = self.DeclareAbstractState(Value[object](None))
        self.DeclareStateOutputPort("plan", self._plan_index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def _update(self, context, state):
        if context.get_abstract_state(self._plan_index).get_value() is not None:
            return EventStatus.DidNothing()
        if context.get_time() < self._plan_time:
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._plan_index).set_value(self.compute_plan(context))
        return EventStatus.Succeeded()

    def compute_plan(self, context) -> ApproachPlan:
        """The plan for this context's inputs now (what the event stores); does not change the context."""
        grasps = self.get_input_port(0).Eval(context)
        q_measured = self.GetInputPort("iiwa.position_measured").Eval(context)
        object_poses = None
        if self._station_bodies:
            port = self.GetInputPort("body_poses")
            if port.HasValue(context):
                body_poses = port.Eval(context)
                object_poses = {name: body_poses[index] for name, index in self._station_bodies.items()}
        return plan_approach(self._scene, q_measured, grasps, self._options, object_poses=object_poses)

    @staticmethod
    def AddToBuilder(*, builder, scene: PlanningScene, options: PlannerOptions | None = None, grasps_port=None,
                     iiwa_position_port=None, station=None, plan_time: float = 0.0, period: float = 0.01,
                     name: str = "approach_planner") -> "ApproachPlanner":
        """Adds an ApproachPlanner and connects the ports given.

        Args:
            builder: the DiagramBuilder.
            scene: the planning scene (e.g. `planning_scene_for_station`).
            options: planner options (a scenario's ``grasping.ik``).
            grasps_port: the ranked world-frame grasps (an output port), or None to connect later.
            iiwa_position_port: the measured iiwa positions; with ``station`` and None, its
                ``iiwa.position_measured``.
            station: the `dexdrake.station.Station` (its plant and its diagram's output "body_poses"
                place the objects), or None to plan with the scene's default object poses.
        """
        station_plant = station.plant if station is not None else None
        planner = builder.AddNamedSystem(name, ApproachPlanner(scene, options, station_plant=station_plant,
                                                               plan_time=plan_time, period=period))
        if grasps_port is not None:
            builder.Connect(grasps_port, planner.GetInputPort("grasps"))
        if iiwa_position_port is None and station is not None:
            iiwa_position_port = station.diagram.GetOutputPort("iiwa.position_measured")
        if iiwa_position_port is not None:
            builder.Connect(iiwa_position_port, planner.GetInputPort("iiwa.position_measured"))
        if station_plant is not None:
            builder.Connect(station.diagram.GetOutputPort("body_poses"), planner.GetInputPort("body_poses"))
        return planner


def planning_scene_for_station(scenario, station) -> PlanningScene:
    """A planning scene with the same models as ``station`` (the `dexdrake.station.Station` MakeStation
    built from ``scenario``): the scenario's model directives and its objects, placed at their initial
    poses; the target object is the one the hand may touch at the grasp."""
    placed = station.objects

    def add_models(plant, parser):
        ProcessModelDirectives(ModelDirectives(directives=scenario.directives), plant, parser)
        for item in placed:
            get_object(item.name).add_to_plant(plant, model_name=item.model_name)

    target = next((item for item in placed if item.target), None)
    scene = PlanningScene.build(
        add_models, with_arm_and_table=False,
        target_body_name=None if target is None else f"{target.model_name}::{target.body_name}",
    )
    for item in placed:
        body = scene.plant.get_body(scene.free_bodies[f"{item.model_name}::{item.body_name}"])
        scene.plant.SetDefaultFloatingBaseBodyPose(body, RigidTransform(np.asarray(item.X_WO)))
    return scene
