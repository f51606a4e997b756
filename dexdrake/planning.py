"""Approach planning for the iiwa + Robotiq 3F: inverse kinematics per grasp candidate, then a trajectory.

Given grasp candidates in the world frame (X_WG of the grasp frame G = ``palm_link_robotiq``, +x of G
= approach direction, with the hand's 12 preshape joints) in rank order, `plan_approach` solves
InverseKinematics problems per candidate until one has a pre-grasp, a grasp and a lift:

- pre-grasp: G at X_WG shifted ``pregrasp_distance`` back along the approach axis (-x of G); every
  robot geometry at least ``minimum_distance`` from everything (table, objects, itself);
- grasp: G at X_WG; the hand-vs-target pairs are excluded from the distance constraint (the hand must
  touch the object there) and checked afterwards against ``max_hand_penetration``; the rest of the
  robot keeps ``grasp_minimum_distance`` from everything;
- the approach on until contact (``approach_overshoot`` > 0, a target known): G that far past the
  grasp along +x of G (no distance constraint), and the joint-space line from the grasp towards it
  walked in ``approach_step`` steps up to the last configuration before a hand geometry meets the
  target (deeper than ``contact_depth``) or anything else: that configuration becomes the grasp, as the
  lift trial's guarded approach ends where the hand meets the object (``ApproachPlan.approach_advance``);
- lift: G raised ``lift_height`` in world +z from the grasp, same orientation (hand-target excluded).

The hand's joints are held at the candidate's preshape (locked joints) and every free body (the
objects) at its observed pose; only the 7 iiwa joints are decision variables. Each stage is seeded from
the previous stage's solution (pre-grasp from the current configuration) and pays a small cost for
moving away from its seed. The joint-space moves (start -> pre-grasp, approach, lift) are sampled for
collisions; when the direct move to the pre-grasp collides, two via points (the start's grasp frame and
the pre-grasp raised ``via_clearance``) are solved and checked instead. Each solve is capped at
``max_solver_iterations`` so an infeasible goal fails in tens of ms. The winner's configurations
become a rest-to-rest cubic trajectory
(`make_approach_trajectory`) whose segment durations keep every joint below ``velocity_scale`` times its
velocity limit (dexdrake.arm.VELOCITY_LIMITS).

A scene with nothing reachable yields an `ApproachPlan` with ``success`` False and a message starting
"no reachable grasp", never an exception. Units: metres, radians, seconds.
"""

# No `from __future__ import annotations`: Drake's yaml_load_typed reads PlannerOptions' field types (it is
# the scenario's grasping.ik).
import contextlib
import dataclasses as dc
import math
import time
import typing

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration, GeometrySet, Role
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.solvers import IpoptSolver, SnoptSolver, SolverOptions
from pydrake.systems.framework import DiagramBuilder
from pydrake.trajectories import PiecewisePolynomial

from dexdrake import arm, hand
from dexdrake.errors import DexdrakeError
from dexdrake.evaluation import APPROACH_OVERSHOOT
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.paths import register_package

# Height (m) of the iiwa's shoulder (joint 2 axis) above its base, and the farthest the grasp frame can
# be from it with the arm straight (base -> flange 1.306 m, flange -> grasp frame 0.0824 m). Used to
# reject far candidates before any IK solve.
SHOULDER_HEIGHT = 0.36
GRASP_FRAME_REACH = arm.BASE_TO_FLANGE_STRAIGHT - SHOULDER_HEIGHT + arm.FLANGE_TO_PALM_ORIGIN + 0.02

NO_REACHABLE_GRASP = "no reachable grasp"


@dc.dataclass
class PlannerOptions:
    """Options of `plan_approach`; a scenario's ``grasping.ik`` is one of these."""

    # Pre-grasp standoff (m) back along the grasp frame's approach axis (-x of G).
    pregrasp_distance: float = 0.12
    # Lift height (m) above the grasp pose, world +z.
    lift_height: float = 0.20
    # Minimum signed distance (m) between the robot and everything at the pre-grasp.
    minimum_distance: float = 0.005
    # Minimum signed distance (m) at the grasp and lift for the pairs still checked there (arm vs
    # everything, hand vs table and other objects); the hand-target pairs are excluded.
    grasp_minimum_distance: float = 0.0
    # The deepest (m) any hand geometry may overlap the target at the grasp ("grasp in collision" beyond).
    max_hand_penetration: float = 0.01
    # How far (m) past the candidate's grasp pose the approach may go on while the hand touches nothing
    # (0: it ends at the grasp): a move-until-contact planned on the planning scene's target, as the
    # lift trial's guarded approach of `dexdrake evaluate` goes on (the same 2 cm default,
    # dexdrake.evaluation.APPROACH_OVERSHOOT), so a grasp proposed short of the surface closes where the
    # hand meets the object. It trusts the target's pose in the planning scene (the station's measured
    # body poses in simulation; on hardware the scenario's pose, as the grasp's collision check does):
    # set 0 where that pose is not known to a few mm.
    approach_overshoot: float = APPROACH_OVERSHOOT
    # Step (m) of that walk (the lift trial's approach_step).
    approach_step: float = 0.002
    # The hand-target overlap (m) that ends it: contact (the lift trial's collision_tolerance).
    contact_depth: float = 0.001
    # Distance (m) beyond a pair's bound at which it stops influencing the distance constraint.
    influence_distance: float = 0.02
    # Position tolerance (m) of each IK goal, per axis.
    position_tolerance: float = 0.005
    # Orientation tolerance (rad) of each IK goal (angle of the rotation error).
    orientation_tolerance: float = 0.05
    # Weight of the cost (per rad^2) for moving the iiwa joints away from each stage's seed.
    seed_cost_weight: float = 0.01
    # Weight of the cost that pulls the grasp frame onto its position goal inside the tolerance (per m^2
    # of position error).
    position_cost_weight: float = 1.0e4
    # Weight c of the cost c * (1 - cos(angle error)) that pulls it onto its orientation goal.
    orientation_cost_weight: float = 1.0e3
    # At most this many ranked candidates are tried before reporting "no reachable grasp".
    max_candidates: int = 50
    # Wall-clock budget (s) for trying candidates; the candidate being solved when it runs out finishes.
    max_planning_time: float = 2.0
    # Fraction (0-1] of the iiwa velocity limits the planned trajectory uses.
    velocity_scale: float = 0.5
    # Speed (m/s) of the grasp frame on the approach from the pre-grasp (at most; the joints may cap it).
    approach_speed: float = 0.1
    # Speed (m/s) of the lift (at most).
    lift_speed: float = 0.15
    # Seconds the arm holds still at the grasp while the hand closes.
    close_duration: float = 1.5
    # Seconds the arm holds the lifted object at the end.
    hold_duration: float = 1.0
    # Shortest segment (s) of the trajectory.
    min_segment_duration: float = 0.5
    # The solver: "snopt" or "ipopt".
    solver: str = "snopt"
    # Iteration cap of each IK solve (SNOPT major iterations / IPOPT iterations): an infeasible goal
    # fails fast instead of grinding (hundreds of ms) on it.
    max_solver_iterations: int = 100
    # Configurations checked for collision along each joint-space move (start -> pre-grasp, approach,
    # lift), evenly spaced; 0 checks only the IK solutions.
    path_check_samples: int = 8
    # When the direct move to the pre-grasp collides: the height (m, world z) of the two via points
    # tried instead (the start's grasp frame raised, then the pre-grasp's raised).
    via_clearance: float = 0.2

    def validate(self, prefix: str = "planner ") -> None:
        """`DexdrakeError` naming the first unusable field (``prefix`` + its name, e.g. "grasping.ik.")."""
        if self.solver not in ("snopt", "ipopt"):
            raise DexdrakeError(f"{prefix}solver must be 'snopt' or 'ipopt', got {self.solver!r}")
        if not 0.0 < self.velocity_scale <= 1.0:
            raise DexdrakeError(f"{prefix}velocity_scale must be in (0, 1], got {self.velocity_scale}")
        if not 0.0 <= self.approach_overshoot <= 0.1:
            raise DexdrakeError(f"{prefix}approach_overshoot must be within [0, 0.1] m, got {self.approach_overshoot}")
        for name in ("pregrasp_distance", "position_tolerance", "orientation_tolerance", "influence_distance",
                     "approach_speed", "lift_speed", "min_segment_duration", "approach_step", "contact_depth"):
            if not getattr(self, name) > 0.0:
                raise DexdrakeError(f"{prefix}{name} must be > 0, got {getattr(self, name)}")
        for name in ("lift_height", "minimum_distance", "grasp_minimum_distance", "max_hand_penetration",
                     "seed_cost_weight", "position_cost_weight", "orientation_cost_weight", "max_planning_time",
                     "close_duration", "hold_duration", "via_clearance"):
            if not math.isfinite(getattr(self, name)):
                raise DexdrakeError(f"{prefix}{name} must be a finite number, got {getattr(self, name)}")
        if self.path_check_samples < 0:
            raise DexdrakeError(f"{prefix}path_check_samples must be >= 0, got {self.path_check_samples}")
        if self.max_solver_iterations < 1:
            raise DexdrakeError(f"{prefix}max_solver_iterations must be >= 1, got {self.max_solver_iterations}")
        if self.max_candidates < 1:
            raise DexdrakeError(f"{prefix}max_candidates must be >= 1, got {self.max_candidates}")


# ----------------------------------------------------------------------------------------------------
# The planning scene.


class PlanningScene:
    """A plant + scene graph diagram that IK plans in: the arm, the hand, the table and the objects.

    Built once; every plan works in its own Context (`CreateDefaultContext`), so nothing persists
    between plans. Collisions among the environment (everything that is not the arm or the hand: the
    table and the objects) are filtered out, so an object resting on the table does not violate the
    distance constraints.

    Attributes: ``diagram``, ``plant``, ``scene_graph``, ``iiwa`` and ``hand`` (model instances),
    ``grasp_frame`` (the hand's G), ``target_body_name`` (the object the hand may touch, or None).
    """

    def __init__(self, *, diagram, plant, scene_graph, target_body_name: str | None = None):
        self.diagram = diagram
        self.plant = plant
        self.scene_graph = scene_graph
        self.iiwa = plant.GetModelInstanceByName(arm.IIWA_MODEL_NAME)
        self.hand = plant.GetModelInstanceByName(hand.MODEL_NAME)
        self.grasp_frame = plant.GetFrameByName(hand.GRASP_FRAME, self.hand)
        self.iiwa_position_indices = np.array(
            [plant.GetJointByName(name, self.iiwa).position_start() for name in arm.JOINT_NAMES]
        )
        # Free bodies (the objects) by scoped name "model_instance::body".
        self.free_bodies = {}
        for index in sorted(plant.GetFloatingBaseBodies()):
            body = plant.get_body(index)
            self.free_bodies[f"{plant.GetModelInstanceName(body.model_instance())}::{body.name()}"] = index
        self.target_body_name = None if target_body_name is None else self._scoped_name(target_body_name)
        inspector = scene_graph.model_inspector()
        robot_bodies = plant.GetBodiesKinematicallyAffectedBy(
            [plant.GetJointByName(name, self.iiwa).index() for name in arm.JOINT_NAMES]
        )
        self._robot_geometries = []
        self._environment_geometries = []
        for geometry_id in inspector.GetAllGeometryIds(Role.kProximity):
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(geometry_id))
            if body.index() in robot_bodies:
                self._robot_geometries.append(geometry_id)
            else:
                self._environment_geometries.append(geometry_id)
        self._hand_geometries = [
            g for g in self._robot_geometries
            if plant.GetBodyFromFrameId(inspector.GetFrameId(g)).model_instance() == self.hand
        ]
        scene_graph.collision_filter_manager().Apply(
            CollisionFilterDeclaration().ExcludeWithin(GeometrySet(self._environment_geometries))
        )

    @classmethod
    def build(
        cls,
        add_models: typing.Callable | None = None,
        *,
        with_arm_and_table: bool = True,
        target_body_name: str | None = None,
    ) -> "PlanningScene":
        """A scene with the arm and hand (`dexdrake.arm.add_arm_and_hand`) and the table (`add_table`)
        (unless ``with_arm_and_table`` is False: then ``add_models`` adds them, e.g. from a scenario's
        model directives), plus whatever ``add_models(plant, parser)`` adds (e.g. the objects:
        ``lambda plant, parser: model.add_to_plant(plant)``). ``target_body_name`` names the object the
        hand may touch at the grasp."""
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
        parser = Parser(plant)
        register_package(parser)
        if with_arm_and_table:
            arm.add_arm_and_hand(plant, parser)
            arm.add_table(plant, parser)
        if add_models is not None:
            add_models(plant, parser)
        plant.Finalize()
        diagram = builder.Build()
        return cls(diagram=diagram, plant=plant, scene_graph=scene_graph, target_body_name=target_body_name)

    @property
    def free_body_names(self) -> tuple[str, ...]:
        """Scoped names ("model_instance::body") of the free bodies."""
        return tuple(self.free_bodies)

    def _scoped_name(self, name: str) -> str:
        """The scoped free-body name for ``name`` (scoped, or a body name that is unique among them)."""
        if name in self.free_bodies:
            return name
        matches = [scoped for scoped in self.free_bodies if scoped.split("::")[-1] == name]
        if len(matches) == 1:
            return matches[0]
        known = ", ".join(self.free_bodies) or "none"
        reason = "is ambiguous" if matches else "is not a free body here"
        raise DexdrakeError(f"planning scene: '{name}' {reason}; use one of the scoped names ({known})")

    def CreateDefaultContext(self):
        """A fresh diagram context (the plant's default positions; objects at their default poses)."""
        return self.diagram.CreateDefaultContext()

    def target_geometries(self, target_body_name: str | None = None) -> list:
        name = self.target_body_name if target_body_name is None else target_body_name
        if name is None:
            return []
        inspector = self.scene_graph.model_inspector()
        frame_id = self.plant.GetBodyFrameIdOrThrow(self.free_bodies[self._scoped_name(name)])
        return [g for g in inspector.GetGeometries(frame_id, Role.kProximity)]

    def set_object_poses(self, context, object_poses: dict | None) -> None:
        """Place free bodies: ``object_poses`` maps a free body's name (scoped "model::body", or a unique
        body name) to X_WB (RigidTransform or 4x4)."""
        plant_context = self.plant.GetMyMutableContextFromRoot(context)
        for name, X_WB in (object_poses or {}).items():
            body = self.plant.get_body(self.free_bodies[self._scoped_name(name)])
            X_WB = X_WB if isinstance(X_WB, RigidTransform) else RigidTransform(np.asarray(X_WB, dtype=float))
            self.plant.SetFreeBodyPose(plant_context, body, X_WB)

    def query_object(self, context):
        return self.scene_graph.get_query_output_port().Eval(self.scene_graph.GetMyContextFromRoot(context))

    def min_robot_distance(self, context, q_iiwa, max_distance: float = 0.1, exclude_target: bool = False):
        """(distance, "A vs B"): the smallest signed distance (m) between a robot geometry and anything it
        may collide with, at iiwa positions ``q_iiwa`` (the rest of the context unchanged); (inf, "")
        when nothing is within ``max_distance``."""
        plant_context = self.plant.GetMyMutableContextFromRoot(context)
        self.plant.SetPositions(plant_context, self.iiwa, np.asarray(q_iiwa, dtype=float))
        query = self.query_object(context)
        inspector = query.inspector()
        excluded = set(self.target_geometries()) if exclude_target else set()
        hand_set = set(self._hand_geometries)
        best, pair = math.inf, ""
        for result in query.ComputeSignedDistancePairwiseClosestPoints(max_distance):
            if exclude_target and ({result.id_A, result.id_B} & excluded) and ({result.id_A, result.id_B} & hand_set):
                continue
            if result.distance < best:
                best, pair = result.distance, f"{inspector.GetName(result.id_A)} vs {inspector.GetName(result.id_B)}"
        return best, pair

    def hand_target_penetration(self, context, q_iiwa) -> float:
        """The deepest overlap (m, >= 0) between a hand geometry and the target at ``q_iiwa``."""
        target = self.target_geometries()
        if not target:
            return 0.0
        plant_context = self.plant.GetMyMutableContextFromRoot(context)
        self.plant.SetPositions(plant_context, self.iiwa, np.asarray(q_iiwa, dtype=float))
        query = self.query_object(context)
        deepest = 0.0
        for id_hand in self._hand_geometries:
            for id_target in target:
                distance = query.ComputeSignedDistancePairClosestPoints(id_hand, id_target).distance
                deepest = max(deepest, -distance)
        return deepest

    def grasp_frame_pose(self, context, q_iiwa) -> RigidTransform:
        """X_WG (forward kinematics) at iiwa positions ``q_iiwa``."""
        plant_context = self.plant.GetMyMutableContextFromRoot(context)
        self.plant.SetPositions(plant_context, self.iiwa, np.asarray(q_iiwa, dtype=float))
        return self.plant.CalcRelativeTransform(plant_context, self.plant.world_frame(), self.grasp_frame)


# ----------------------------------------------------------------------------------------------------
# Results.


@dc.dataclass(frozen=True)
class CandidateOutcome:
    """What happened to one tried candidate (``index`` into the ranked input)."""

    index: int
    # None when all three stages were solved; otherwise e.g. "pregrasp IK infeasible".
    failure: str | None
    # Wall-clock seconds of each IK solve made for this candidate.
    solve_times: tuple[float, ...] = ()


@dc.dataclass(frozen=True)
class ApproachTrajectory:
    """A rest-to-rest cubic joint trajectory of the iiwa (7 positions, rad) on [0, end_time] (s).

    Knot times (s from the trajectory start): at ``pregrasp_time`` the arm is at q_pregrasp, at
    ``grasp_time`` at q_grasp (after a slow approach), it holds still until ``close_end_time`` while the
    hand closes, reaches q_lift at ``lift_time`` and holds there until ``end_time``.
    """

    trajectory: PiecewisePolynomial
    pregrasp_time: float
    grasp_time: float
    close_end_time: float
    lift_time: float
    end_time: float

    def value(self, t: float) -> np.ndarray:
        """q (7,) at time t (s), clamped to [0, end_time]."""
        return self.trajectory.value(min(max(float(t), 0.0), self.end_time)).reshape(-1)


@dc.dataclass(frozen=True)
class ApproachPlan:
    """The result of `plan_approach`.

    ``success`` is True when a candidate had all three IK stages solved; then ``chosen_index`` indexes
    the ranked input, ``X_WG`` (4x4) and ``hand_joints`` (12,) are that candidate's, the q_* are iiwa
    positions (7,) and ``trajectory`` starts at ``q_start``. ``outcomes`` lists every tried candidate;
    ``num_tried`` = len(outcomes). ``message`` is one line for people ("no reachable grasp: ..." when
    nothing was reachable).
    """

    success: bool
    message: str
    q_start: np.ndarray
    outcomes: tuple[CandidateOutcome, ...]
    planning_time: float
    num_candidates: int
    chosen_index: int | None = None
    X_WG: np.ndarray | None = None
    hand_joints: np.ndarray | None = None
    # Via configurations (7,) between q_start and q_pregrasp (empty when the direct move is free).
    q_vias: tuple[np.ndarray, ...] = ()
    q_pregrasp: np.ndarray | None = None
    q_grasp: np.ndarray | None = None
    q_lift: np.ndarray | None = None
    trajectory: ApproachTrajectory | None = None
    # How far (m) past the candidate's X_WG, along its approach axis, the planned approach ends (q_grasp):
    # 0 unless it went on (PlannerOptions.approach_overshoot), and whether it ended there because the
    # hand would have met something next (False: it went the whole overshoot, or not at all).
    approach_advance: float = 0.0
    approach_contact: bool = False

    @property
    def num_tried(self) -> int:
        return len(self.outcomes)

    @property
    def solve_times(self) -> tuple[float, ...]:
        """Every IK solve's wall-clock seconds, in order."""
        return tuple(t for outcome in self.outcomes for t in outcome.solve_times)

    @property
    def failures(self) -> dict[int, str]:
        """Candidate index -> failure reason, for the candidates that failed."""
        return {o.index: o.failure for o in self.outcomes if o.failure is not None}

    def to_json(self) -> dict:
        return {
            "success": self.success,
            "message": self.message,
            "chosen_index": self.chosen_index,
            "candidates": self.num_candidates,
            "tried": self.num_tried,
            "failures": {str(k): v for k, v in self.failures.items()},
            "planning_time_ms": round(1e3 * self.planning_time, 3),
            "trajectory_duration_s": None if self.trajectory is None else round(self.trajectory.end_time, 3),
            "approach_advance_mm": round(1e3 * self.approach_advance, 1),
            "approach_contact": self.approach_contact,
        }

    @property
    def approach_summary(self) -> str:
        """How the approach ended past the grasp, for messages ("" when it ended at the grasp)."""
        if self.approach_contact and self.approach_advance == 0.0:
            return "the approach ended at it, the hand touching next"
        if self.approach_contact:
            return f"the approach went on {1e3 * self.approach_advance:.0f} mm past it until contact"
        if self.approach_advance > 0.0:
            return f"the approach went on {1e3 * self.approach_advance:.0f} mm past it, touching nothing"
        return ""


# ----------------------------------------------------------------------------------------------------
# IK.


def _make_solver(options: PlannerOptions):
    """(solver, SolverOptions) for ``options.solver`` with the iteration cap."""
    name = options.solver
    solver = SnoptSolver() if name == "snopt" else IpoptSolver()
    if not solver.available() or not solver.enabled():
        raise DexdrakeError(f"the IK solver '{name}' is not available in this Drake build; use 'snopt' or 'ipopt'")
    solver_options = SolverOptions()
    if name == "snopt":
        solver_options.SetOption(solver.solver_id(), "Major iterations limit", int(options.max_solver_iterations))
    else:
        solver_options.SetOption(solver.solver_id(), "max_iter", int(options.max_solver_iterations))
    return solver, solver_options


def _solve_ik(scene: PlanningScene, context, X_WG: RigidTransform, q_seed: np.ndarray,
              minimum_distance: float | None, options: PlannerOptions, solver) -> tuple[np.ndarray | None, float]:
    """One IK solve for the iiwa joints putting G at X_WG, every robot geometry at least
    ``minimum_distance`` (m) from what it may collide with (None: no distance constraint);
    (q (7,) or None, wall seconds)."""
    plant = scene.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    started = time.perf_counter()
    ik = InverseKinematics(plant, plant_context, with_joint_limits=True)
    q = ik.q()
    tolerance = np.full(3, options.position_tolerance)
    ik.AddPositionConstraint(scene.grasp_frame, np.zeros(3), plant.world_frame(),
                             X_WG.translation() - tolerance, X_WG.translation() + tolerance)
    ik.AddOrientationConstraint(plant.world_frame(), X_WG.rotation(), scene.grasp_frame, RotationMatrix(),
                                options.orientation_tolerance)
    ik.AddPositionCost(plant.world_frame(), X_WG.translation(), scene.grasp_frame, np.zeros(3),
                       options.position_cost_weight * np.eye(3))
    ik.AddOrientationCost(plant.world_frame(), X_WG.rotation(), scene.grasp_frame, RotationMatrix(),
                          options.orientation_cost_weight)
    if minimum_distance is not None:
        ik.AddMinimumDistanceLowerBoundConstraint(minimum_distance, options.influence_distance)
    q_guess = plant.GetPositions(plant_context).copy()
    q_guess[scene.iiwa_position_indices] = q_seed
    iiwa_variables = q[scene.iiwa_position_indices]
    prog = ik.get_mutable_prog()
    prog.AddQuadraticErrorCost(options.seed_cost_weight * np.eye(len(q_seed)), q_seed, iiwa_variables)
    solver, solver_options = solver
    result = solver.Solve(prog, q_guess, solver_options)
    elapsed = time.perf_counter() - started
    if not result.is_success():
        return None, elapsed
    return np.asarray(result.GetSolution(iiwa_variables), dtype=float), elapsed


def _pregrasp_pose(X_WG: RigidTransform, distance: float) -> RigidTransform:
    # Back along G's +x (the approach axis): p_WGpre = p_WG - distance * x_WG.
    x_W = X_WG.rotation().matrix()[:, 0]
    return RigidTransform(X_WG.rotation(), X_WG.translation() - distance * x_W)


def _advanced_pose(X_WG: RigidTransform, distance: float) -> RigidTransform:
    # On along G's +x: p = p_WG + distance * x_WG.
    return _pregrasp_pose(X_WG, -distance)


def _lift_pose(X_WG: RigidTransform, height: float) -> RigidTransform:
    return RigidTransform(X_WG.rotation(), X_WG.translation() + np.array([0.0, 0.0, height]))


def _reach_failure(X_WG: RigidTransform, X_WPre: RigidTransform) -> str | None:
    shoulder = np.array([0.0, 0.0, SHOULDER_HEIGHT])
    farthest = max(np.linalg.norm(X.translation() - shoulder) for X in (X_WG, X_WPre))
    if farthest > GRASP_FRAME_REACH:
        return f"out of reach ({farthest:.2f} m from the shoulder, reach {GRASP_FRAME_REACH:.2f} m)"
    return None


def _plan_candidate(scene, context, X_WG, joints, q_start, options, solver):
    """(failure or None, (q_pregrasp, q_grasp, q_lift) or None, solve times) for one candidate."""
    plant = scene.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    hand.set_joint_positions(plant, plant_context, scene.hand, hand.clip_to_limits(joints))
    X_WPre = _pregrasp_pose(X_WG, options.pregrasp_distance)
    failure = _reach_failure(X_WG, X_WPre)
    if failure is not None:
        return failure, None, ()
    times = []
    q_pregrasp, elapsed = _solve_ik(scene, context, X_WPre, q_start, options.minimum_distance, options, solver)
    times.append(elapsed)
    if q_pregrasp is None:
        return "pregrasp IK infeasible", None, tuple(times)
    overshoot = options.approach_overshoot if scene.target_geometries() else 0.0
    q_overshoot = None
    with _hand_may_touch_target(scene, context):
        q_grasp, elapsed = _solve_ik(scene, context, X_WG, q_pregrasp, options.grasp_minimum_distance, options, solver)
        times.append(elapsed)
        if q_grasp is None:
            return "grasp IK infeasible", None, tuple(times)
        if overshoot > 0.0:
            # The end of the walk, free of the distance constraint: where a walk that goes on to the end
            # would meet the table, it stops before (the walk checks every configuration itself).
            q_overshoot, elapsed = _solve_ik(scene, context, _advanced_pose(X_WG, overshoot), q_grasp, None,
                                             options, solver)
            times.append(elapsed)
    penetration = scene.hand_target_penetration(context, q_grasp)
    if penetration > options.max_hand_penetration:
        return f"grasp in collision (hand {1e3 * penetration:.0f} mm inside the object)", None, tuple(times)
    advance, contact = 0.0, False
    if q_overshoot is not None and penetration <= options.contact_depth:
        q_grasp, fraction, contact = _walk_until_contact(scene, context, X_WG, q_grasp, q_overshoot, overshoot,
                                                         options)
        advance = fraction * overshoot
        X_WG = _advanced_pose(X_WG, advance)
    with _hand_may_touch_target(scene, context):
        q_lift, elapsed = _solve_ik(scene, context, _lift_pose(X_WG, options.lift_height), q_grasp,
                                    options.grasp_minimum_distance, options, solver)
        times.append(elapsed)
    if q_lift is None:
        return "lift IK infeasible", None, tuple(times)
    for name, q_from, q_to in (("approach", q_pregrasp, q_grasp), ("lift", q_grasp, q_lift)):
        failure = _path_failure(scene, context, q_from, q_to, True, options.path_check_samples)
        if failure is not None:
            return f"{name} in collision ({failure})", None, tuple(times)
    vias = []
    failure = _path_failure(scene, context, q_start, q_pregrasp, False, options.path_check_samples)
    if failure is not None:
        # Up from the start, across above the pre-grasp, down to it.
        raise_W = np.array([0.0, 0.0, options.via_clearance])
        X_WStart = scene.grasp_frame_pose(context, q_start)
        for X_WVia, q_seed in ((RigidTransform(X_WStart.rotation(), X_WStart.translation() + raise_W), q_start),
                               (RigidTransform(X_WPre.rotation(), X_WPre.translation() + raise_W), q_pregrasp)):
            q_via, elapsed = _solve_ik(scene, context, X_WVia, q_seed, options.minimum_distance, options, solver)
            times.append(elapsed)
            if q_via is None:
                return f"path to pregrasp in collision ({failure}; no via point)", None, tuple(times)
            vias.append(q_via)
        path = [q_start, *vias, q_pregrasp]
        for q_from, q_to in zip(path[:-1], path[1:]):
            via_failure = _path_failure(scene, context, q_from, q_to, False, options.path_check_samples)
            if via_failure is not None:
                return f"path to pregrasp in collision ({via_failure}, also through via points)", None, tuple(times)
    return None, (tuple(vias), q_pregrasp, q_grasp, q_lift, advance, contact), tuple(times)


@contextlib.contextmanager
def _hand_may_touch_target(scene, context):
    """Within: the hand-target pairs are filtered out of ``context``'s collisions (the IK distance
    constraints at the grasp and the lift, where the hand holds the target)."""
    target = scene.target_geometries()
    if not target:
        yield
        return
    manager = scene.scene_graph.collision_filter_manager(scene.scene_graph.GetMyMutableContextFromRoot(context))
    filter_id = manager.ApplyTransient(
        CollisionFilterDeclaration().ExcludeBetween(GeometrySet(scene._hand_geometries), GeometrySet(target)))
    try:
        yield
    finally:
        manager.RemoveDeclaration(filter_id)


def _walk_until_contact(scene, context, X_WG: RigidTransform, q_grasp, q_overshoot, overshoot: float,
                        options: PlannerOptions):
    """(q, fraction, contact): the last configuration on the joint-space line q_grasp -> q_overshoot,
    walked in steps of about ``approach_step`` along the ``overshoot`` m it spans, before a hand geometry
    overlaps the target by more than ``contact_depth`` or the robot meets anything else (closer than at
    q_grasp and below zero); how far along the line it is (0: q_grasp itself); whether such contact
    ended it. (q_grasp, 0, False) when the grasp frame leaves the straight approach from X_WG by more
    than ``position_tolerance`` on the way (q_overshoot on another IK branch: the line is no approach)."""
    allowed = _collision_bound(scene, context, q_grasp, exclude_target=True)
    steps = max(int(math.ceil(overshoot / options.approach_step - 1e-9)), 1)
    q_last, fraction = q_grasp, 0.0
    for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
        q = (1.0 - s) * q_grasp + s * q_overshoot
        p_WG = _advanced_pose(X_WG, s * overshoot).translation()
        if np.linalg.norm(scene.grasp_frame_pose(context, q).translation() - p_WG) > options.position_tolerance:
            return q_grasp, 0.0, False
        if scene.hand_target_penetration(context, q) > options.contact_depth:
            return q_last, fraction, True
        if scene.min_robot_distance(context, q, exclude_target=True)[0] < allowed:
            return q_last, fraction, True
        q_last, fraction = q, float(s)
    return q_last, fraction, False


def _collision_bound(scene, context, q_from, exclude_target: bool) -> float:
    """The robot distance (m) below which a configuration moved to from ``q_from`` collides anew: below
    zero and below q_from's own (a start already touching something, e.g. fingertips resting on the
    table, is not a new collision)."""
    start, _ = scene.min_robot_distance(context, q_from, exclude_target=exclude_target)
    return min(0.0, start) - 1e-3


def _path_failure(scene, context, q_from, q_to, exclude_target: bool, samples: int) -> str | None:
    """The colliding pair on the joint-space segment q_from -> q_to, or None. A configuration counts as
    colliding when its distance is below zero and below the segment start's (a start already touching
    something, e.g. fingertips resting on the table, is not a new collision)."""
    if samples <= 0:
        return None
    allowed = _collision_bound(scene, context, q_from, exclude_target)
    for s in np.linspace(0.0, 1.0, samples + 1)[1:]:
        distance, pair = scene.min_robot_distance(context, (1.0 - s) * q_from + s * q_to, exclude_target=exclude_target)
        if distance < allowed:
            return f"{pair} at {1e3 * distance:.0f} mm, {100 * s:.0f}% along"
    return None


def plan_approach(
    scene: PlanningScene,
    q_start,
    grasps: GraspCandidates,
    options: PlannerOptions | None = None,
    *,
    context=None,
    object_poses: dict | None = None,
) -> ApproachPlan:
    """Tries ``grasps`` (frame "world", rank order) until one has pre-grasp, grasp and lift IK solutions.

    Args:
        scene: the planning scene (arm, hand, table, objects).
        q_start: the iiwa's current joint positions (7,), rad; the pre-grasp solve starts here and so
            does the trajectory.
        grasps: candidates with ``frame == "world"``: X_WG of the grasp frame and 12 preshape joints.
        options: `PlannerOptions` (defaults when None).
        context: a scene context to plan in (a fresh one when None); it is modified.
        object_poses: body name -> X_WB of free bodies (the objects), applied to the context first.

    Returns:
        An `ApproachPlan`; ``success`` False (message "no reachable grasp: ...") when none worked.
    """
    options = options or PlannerOptions()
    options.validate()
    q_start = np.asarray(q_start, dtype=float).reshape(-1)
    if q_start.shape != (arm.NUM_JOINTS,) or not np.all(np.isfinite(q_start)):
        raise DexdrakeError(f"plan_approach: q_start must be {arm.NUM_JOINTS} finite joint angles (rad), got {q_start}")
    if grasps.frame != "world":
        raise DexdrakeError(f"plan_approach: grasps must be in the 'world' frame, got '{grasps.frame}'; "
                            "transform them with GraspCandidates.transformed(X_WF, 'world')")
    started = time.perf_counter()
    solver = _make_solver(options)
    context = scene.CreateDefaultContext() if context is None else context
    scene.set_object_poses(context, object_poses)
    plant = scene.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    for name in hand.MOVING_JOINT_NAMES:
        plant.GetJointByName(name, scene.hand).Lock(plant_context)
    for index in scene.free_bodies.values():
        plant.get_body(index).Lock(plant_context)
    outcomes = []
    stopped_by_time = False
    for index in range(min(len(grasps), options.max_candidates)):
        if time.perf_counter() - started > options.max_planning_time:
            stopped_by_time = True
            break
        X_WG = RigidTransform(grasps.poses[index])
        failure, solution, times = _plan_candidate(scene, context, X_WG, grasps.joints[index], q_start, options,
                                                   solver)
        outcomes.append(CandidateOutcome(index=index, failure=failure, solve_times=times))
        if solution is None:
            continue
        vias, q_pregrasp, q_grasp, q_lift, advance, contact = solution
        trajectory = make_approach_trajectory(q_start, q_pregrasp, q_grasp, q_lift, options, vias=vias,
                                              approach_length=options.pregrasp_distance + advance)
        plan = ApproachPlan(
            success=True, message="", q_start=q_start, outcomes=tuple(outcomes),
            planning_time=time.perf_counter() - started, num_candidates=len(grasps), chosen_index=index,
            X_WG=grasps.poses[index], hand_joints=grasps.joints[index].copy(), q_vias=vias, q_pregrasp=q_pregrasp,
            q_grasp=q_grasp, q_lift=q_lift, trajectory=trajectory, approach_advance=advance, approach_contact=contact)
        onward = f"; {plan.approach_summary}" if plan.approach_summary else ""
        tried = f"grasp {index} reachable ({len(outcomes)} of {len(grasps)} candidates tried){onward}"
        return dc.replace(plan, message=tried)
    if not len(grasps):
        detail = "no grasp candidates were given"
    else:
        reasons: dict[str, int] = {}
        for outcome in outcomes:
            reasons[outcome.failure] = reasons.get(outcome.failure, 0) + 1
        summary = ", ".join(f"{count} {reason}" for reason, count in reasons.items())
        detail = f"tried {len(outcomes)} of {len(grasps)} candidates ({summary})"
        if stopped_by_time:
            detail += f"; stopped at the {options.max_planning_time:g} s planning budget"
    return ApproachPlan(
        success=False, message=f"{NO_REACHABLE_GRASP}: {detail}", q_start=q_start, outcomes=tuple(outcomes),
        planning_time=time.perf_counter() - started, num_candidates=len(grasps),
    )


# ----------------------------------------------------------------------------------------------------
# Trajectory.


def rest_to_rest_duration(q_from, q_to, velocity_limits, velocity_scale: float, minimum: float = 0.0) -> float:
    """Seconds for a rest-to-rest cubic from q_from to q_to whose peak joint speed (1.5 * |dq| / T for a
    cubic with zero end velocities) stays at or below ``velocity_scale`` * ``velocity_limits``."""
    delta = np.abs(np.asarray(q_to, dtype=float) - np.asarray(q_from, dtype=float))
    return max(float(np.max(1.5 * delta / (velocity_scale * np.asarray(velocity_limits)))), minimum)


def make_approach_trajectory(q_start, q_pregrasp, q_grasp, q_lift, options: PlannerOptions | None = None,
                             velocity_limits=None, vias=(), approach_length: float | None = None) -> ApproachTrajectory:
    """The iiwa trajectory start -> [vias] -> pre-grasp -> (slow) grasp -> pause while closing -> lift -> hold.

    Each move is a cubic with zero velocity at both ends (CubicHermite), long enough that no joint
    exceeds ``options.velocity_scale`` times ``velocity_limits`` (default dexdrake.arm.VELOCITY_LIMITS,
    rad/s), the approach no faster than ``approach_speed`` and the lift no faster than ``lift_speed``
    (m/s, measured on the planned straight-line distance: ``approach_length``, default
    ``options.pregrasp_distance``, and ``lift_height``), and no segment shorter than
    ``min_segment_duration``.
    """
    options = options or PlannerOptions()
    approach_length = options.pregrasp_distance if approach_length is None else float(approach_length)
    limits = arm.VELOCITY_LIMITS if velocity_limits is None else np.asarray(velocity_limits, dtype=float)
    scale, shortest = options.velocity_scale, options.min_segment_duration
    moves = [np.asarray(q, dtype=float).reshape(-1) for q in (q_start, *vias, q_pregrasp)]
    knots = moves + [np.asarray(q, dtype=float).reshape(-1) for q in (q_grasp, q_grasp, q_lift, q_lift)]
    durations = [rest_to_rest_duration(a, b, limits, scale, shortest) for a, b in zip(moves[:-1], moves[1:])]
    first = len(durations)  # index of the pre-grasp knot
    durations += [
        rest_to_rest_duration(knots[first], knots[first + 1], limits, scale,
                              max(shortest, 1.5 * approach_length / options.approach_speed)),
        max(options.close_duration, 1e-3),
        rest_to_rest_duration(knots[first + 2], knots[first + 3], limits, scale,
                              max(shortest, 1.5 * options.lift_height / options.lift_speed)),
        max(options.hold_duration, 1e-3),
    ]
    breaks = np.concatenate([[0.0], np.cumsum(durations)])
    samples = np.stack(knots, axis=1)
    trajectory = PiecewisePolynomial.CubicHermite(breaks, samples, np.zeros_like(samples))
    return ApproachTrajectory(trajectory=trajectory, pregrasp_time=breaks[first], grasp_time=breaks[first + 1],
                              close_end_time=breaks[first + 2], lift_time=breaks[first + 3],
                              end_time=breaks[first + 4])
