# Exercises every Scenario option at least once (smoke-tested like every scenario). Not a sensible
# experiment: a reference for the syntax of each field.
OneOfEverything:
  random_seed: 7
  simulation_duration: 4.0
  simulator_config:
    integration_scheme: runge_kutta3
    max_step_size: 0.01
    accuracy: 0.001
    use_error_control: false
    target_realtime_rate: 0.0
    publish_every_time_step: false
  plant_config:
    time_step: 0.002
    discrete_contact_approximation: sap
    contact_model: point
    penetration_allowance: 0.001
    stiction_tolerance: 0.0001
  directives:
  - add_directives: {file: package://dexdrake/iiwa14_robotiq.dmd.yaml}
  - add_model: {name: table, file: package://dexdrake/table.sdf}
  - add_weld:
      parent: world
      child: table::table_top
      X_PC: {translation: [0.6, 0.0, 0.0], rotation: !Rpy {deg: [0.0, 0.0, 5.0]}}
  # A fixed frame to mount a camera on (over the table's far edge).
  - add_frame:
      name: overhead_mount
      X_PF:
        base_frame: table::table_top
        translation: [0.0, 0.0, 0.9]
        rotation: !Rpy {deg: [180.0, 0.0, 90.0]}
  objects:
  # A random position (uniform over a 10 cm square, sampled with random_seed), turned about z.
  - name: cylinder_00
    model_name: random_cylinder
    target: true
    resting_pose: 0
    pose:
      base_frame: table::table_top
      translation: !UniformVector {min: [-0.1, -0.05, 0.0], max: [0.0, 0.05, 0.0]}
      rotation: !Rpy {deg: [0.0, 0.0, 30.0]}
  # A full pose (no resting pose), given in the world frame.
  - name: foam_brick
    resting_pose: null
    pose:
      base_frame: world
      translation: [0.6, 0.25, 0.03]
      rotation: !AngleAxis {angle_deg: 15.0, axis: [0.0, 0.0, 1.0]}
  initial_positions:
    iiwa14:
      iiwa_joint_1: [0.1]
      iiwa_joint_2: [-0.3]
      iiwa_joint_3: [0.0]
      iiwa_joint_4: [-2.0]
      iiwa_joint_5: [0.0]
      iiwa_joint_6: [1.0]
      iiwa_joint_7: [0.0]
    robotiq_3f:
      finger_1_joint_1: [0.3]
      finger_2_joint_1: [0.3]
      finger_middle_joint_1: [0.3]
  cameras:
    camera0:
      width: 320
      height: 240
      focal: !FovDegrees {y: 50.0}
      z_near: 0.1
      z_far: 3.0
      rgb: true
      depth: true
      label: true
      renderer_name: default
      renderer_class: RenderEngineVtk
      X_PB:
        base_frame: overhead_mount
    wrist:
      width: 160
      height: 120
      rgb: true
      depth: true
      label: false
      X_PB:
        base_frame: robotiq_3f::palm_link_robotiq
        translation: [0.0, 0.0, 0.08]
        rotation: !Rpy {deg: [0.0, 90.0, 0.0]}
  model_drivers:
    iiwa14: !IiwaDriver
      hand_model_name: robotiq_3f
      control_mode: position_and_torque
      ext_joint_filter_tau: 0.01
      lcm_bus: default
      lcm_status_period: 0.005
    robotiq_3f: !Robotiq3FDriver
      status_period: 0.01
      min_speed: 25.5
      max_speed: 127.4
      controller:
        stiffness: 20.0
        damping: 1.0
        min_force_fraction: 0.25
      stopped_rate: 5.0
      settle_time: 0.05
      position_tolerance: 4.0
      hostname: 192.168.1.11
      port: 502
      unit_id: 0
  grasping:
    generator: !DexGan {checkpoint: pretrained://generator}
    num_samples: 200
    evaluator:
      checkpoint: pretrained://evaluator
      threshold: 0.4
    affordance:
      task: hand over
      part: null
      num_nearest: 30
    ik:
      pregrasp_distance: 0.12
      lift_height: 0.2
      minimum_distance: 0.005
      grasp_minimum_distance: 0.0
      max_hand_penetration: 0.01
      approach_overshoot: 0.02
      approach_step: 0.002
      contact_depth: 0.001
      influence_distance: 0.02
      position_tolerance: 0.005
      orientation_tolerance: 0.05
      seed_cost_weight: 0.01
      position_cost_weight: 10000.0
      orientation_cost_weight: 1000.0
      max_candidates: 30
      max_planning_time: 2.0
      velocity_scale: 0.4
      approach_speed: 0.1
      lift_speed: 0.15
      close_duration: 1.5
      hold_duration: 1.0
      min_segment_duration: 0.5
      solver: snopt
      max_solver_iterations: 100
      path_check_samples: 8
      via_clearance: 0.2
    camera: camera0
    device: cpu
    lift_success_height: 0.15
  visualization:
    publish_period: 0.05
    publish_contacts: false
    publish_proximity: true
    publish_inertia: false

# Every field at its default (the dataclass defaults in dexdrake/scenario.py), smoke-tested like the
# others: the defaults alone build and simulate (Drake hardware_sim keeps the same check).
Defaults: {}
