# The paper's task-oriented grasping table (DexAfford-Prompt) as scenarios: one held-out test object
# per task, resting in its most likely pose 0.5 m in front of the arm, seen by the default scenario's
# camera (depth, label and RGB). `grasping.affordance.task` names the task; the offline backends
# (scene naming, the part table, per-part render labels) choose and segment the part, and the KNN
# filter keeps the 30 grasps on it. `dexdrake run scenarios/tasks.yaml --scenario_name HammerHandOver`;
# `python -m dexdrake.affordance.evaluate` runs them all from random poses and views (docs/affordance.md).

HammerHandOver:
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
  grasping:
    generator: !Heuristic {}
    num_samples: 400
    affordance: {task: hand over}
  visualization: &visualization {publish_contacts: false}

HammerUse:
  objects:
  - {name: hammer, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {generator: !Heuristic {}, num_samples: 400, affordance: {task: use}}
  visualization: *visualization

PanGrab:
  objects:
  - {name: frying_pan, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {generator: !Heuristic {}, num_samples: 400, affordance: {task: grab}}
  visualization: *visualization

SprayUse:
  objects:
  - {name: spray_bottle, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {generator: !Heuristic {}, num_samples: 400, affordance: {task: use}}
  visualization: *visualization

BrushGrab:
  objects:
  - {name: scrub_brush, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {generator: !Heuristic {}, num_samples: 400, affordance: {task: grab}}
  visualization: *visualization

MugPour:
  objects:
  - {name: mug, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {generator: !Heuristic {}, num_samples: 400, affordance: {task: pour}}
  visualization: *visualization

DrillUse:
  objects:
  - {name: power_drill, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {generator: !Heuristic {}, num_samples: 400, affordance: {task: use}}
  visualization: *visualization

BottleOpen:
  objects:
  - {name: water_bottle, target: true, resting_pose: 0, pose: *pose}
  cameras: *cameras
  grasping: {generator: !Heuristic {}, num_samples: 400, affordance: {task: open}}
  visualization: *visualization
