# The target stands on the table's far corner, about 1.0 m from the iiwa's base axis: beyond the arm's
# 0.82 m reach. The run must end with a clear "no reachable grasp" result, not a crash. The camera
# and the perception workspace are moved so that the object is seen and grasps are generated: the
# failure is the planner's (no candidate has pre-grasp, grasp and lift IK solutions), not perception's.
OutOfReach:
  objects:
  - name: tomato_soup_can
    target: true
    pose: {base_frame: table::table_top, translation: [0.35, 0.5, 0.0]}
  cameras:
    camera0:
      name: camera0
      width: 640
      height: 480
      focal: !FovDegrees {y: 45.0}
      depth: true
      label: true
      z_near: 0.1
      z_far: 3.0
      # 0.45 m beyond the object and 0.75 m up, looking back at it 57 degrees below the horizontal.
      X_PB:
        translation: [1.35, 0.5, 0.75]
        rotation: !Rpy {deg: [-147.0, 0.0, 90.0]}
  grasping:
    perception:
      # World-frame box (m) around the far corner of the table (the default box ends at x 0.9, y 0.4).
      workspace_lower: [0.55, 0.15, -0.03]
      workspace_upper: [1.0, 0.65, 0.4]
