# The paper's task-oriented grasping table (DexAfford-Prompt) as scenarios: one held-out test object
# per task, resting in its most likely pose 0.5 m in front of the arm, seen by the default scenario's
# camera (depth, label and RGB). `grasping.affordance.task` names the task; the offline backends
# (scene naming, the part table, per-part render labels) choose and segment the part, and the KNN
# filter keeps the 30 grasps on it. `dexdrake run scenarios/tasks.yaml --scenario_name HammerHandOver`;
# `python -m dexdrake.affordance.evaluate` runs them all from random scenes: a resting pose drawn by its
# probability, a random yaw, position and camera view (docs/affordance.md).

HammerHandOver:
  # Longer than the default's 10 s: the hand closes on its status (up to 5 s) before the 20 cm lift.
  simulation_duration: 15.0
  objects:
  - name: hammer
    target: true
    resting_pose: 0
    pose: &pose {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0], rotation: !Rpy {deg: [0.0, 0.0, 90.0]}}
  cameras: &cameras
    camera0:
      width: 640
      height: 480
      focal: !FovDegrees {y: 45.0}
      rgb: true
      depth: true
      label: true
      z_near: 0.1
      z_far: 3.0
      X_PB:
        translation: [0.95, 0.0, 0.75]
        rotation: !Rpy {deg: [-147.0, 0.0, 90.0]}
  grasping: &grasping
    generator: !Heuristic {}
    num_samples: 400
    # The shipped DexEvaluator ranks the 30 kept grasps (the paper's order); no threshold, so the
    # task's grasps are ranked, not dropped.
    evaluator: {checkpoint: "pretrained://evaluator", threshold: 0.0}
    affordance: {task: hand over}
  visualization: &visualization {publish_contacts: false}

HammerUse:
  simulation_duration: 15.0
  objects:
  - {name: hammer, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {<<: *grasping, affordance: {task: use}}
  visualization: *visualization

PanGrab:
  simulation_duration: 15.0
  objects:
  - {name: frying_pan, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {<<: *grasping, affordance: {task: grab}}
  visualization: *visualization

SprayUse:
  simulation_duration: 15.0
  objects:
  - {name: spray_bottle, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {<<: *grasping, affordance: {task: use}}
  visualization: *visualization

BrushGrab:
  simulation_duration: 15.0
  objects:
  - {name: scrub_brush, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {<<: *grasping, affordance: {task: grab}}
  visualization: *visualization

MugPour:
  simulation_duration: 15.0
  objects:
  - {name: mug, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {<<: *grasping, affordance: {task: pour}}
  visualization: *visualization

DrillUse:
  simulation_duration: 15.0
  objects:
  - {name: power_drill, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {<<: *grasping, affordance: {task: use}}
  visualization: *visualization

BottleOpen:
  simulation_duration: 15.0
  objects:
  - {name: water_bottle, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {<<: *grasping, affordance: {task: open}}
  visualization: *visualization
