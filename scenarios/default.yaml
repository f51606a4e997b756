# The default scenario (`dexdrake run` with no argument): the iiwa 14 with the Robotiq 3F hand, the table
# in front of it (top surface at world z = 0), one soup can resting upright 0.5 m in front of the arm,
# and one RGB-D camera (depth + label) looking at the table from its far side. Every field not given
# here takes the dexdrake.scenario.Scenario default; `dexdrake run --scenario_text '{...}'` overrides.
Default:
  random_seed: 0
  simulation_duration: 10.0
  objects:
  - name: tomato_soup_can
    target: true
    # X_TO in the table-top frame T (z up, on the surface); the can rests in its most likely pose.
    pose:
      base_frame: table::table_top
      translation: [-0.05, 0.0, 0.0]
    resting_pose: 0
  # The camera looks down at the can from its far side, 0.45 m beyond it and 0.75 m up (57 degrees below
  # the horizontal): it sees the can's top as well as its side, which centres the top grasps on the can.
  # Measured by executing each of the 8-10 top-ranked grasps alone: from the Scenario default's lower,
  # farther view 3 of the 6 reachable ones failed (2 tipped the can over); from here 5 of 6, and 6 of 8
  # with a later heuristic sampler, lifted it (the others rose 22 cm but slid 2-3 cm in the hand).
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
      X_PB:
        translation: [0.95, 0.0, 0.75]
        rotation: !Rpy {deg: [-147.0, 0.0, 90.0]}
  grasping:
    generator: !Heuristic {}
    num_samples: 400
    # The scene check (dexdrake.scene_check) drops candidates whose hand meets the table, the can's cloud
    # or space hidden behind other surfaces. The can's own shadow does not count (occluded_by_target:
    # false): counting it rejected the top-ranked grasp, which lifts the can, and 152 of the 400
    # candidates, all by a finger link 3-11 cm behind the can's visible side (issue 10, part 1).
    scene_check: {enabled: true}
  # Meshcat (with `dexdrake run --meshcat` / `--html`): the scene and the grasp markers; contact force
  # arrows off (the grip forces draw long arrows across the view).
  visualization:
    publish_contacts: false
