# The default scenario driven through the hardware interface on this machine's loopback:
#   dexdrake sim-hardware scenarios/hardware.yaml        # the simulated robot (iiwa LCM, Robotiq 3F Modbus TCP)
#   dexdrake run --hardware scenarios/hardware.yaml      # the controller, in a second process
# For the real robot copy "Loopback" and change the hand's hostname / port and the LCM URLs (README).
# The planner's approach goes on past the grasp until the hand meets the object where the scenario
# places it (grasping.ik.approach_overshoot, 2 cm): give the object's real pose, or set it to 0.
# In plain simulation (`dexdrake run scenarios/hardware.yaml`) it is the default scenario.
Loopback:
  random_seed: 0
  simulation_duration: 15.0
  objects:
  - name: tomato_soup_can
    target: true
    pose:
      base_frame: table::table_top
      translation: [-0.05, 0.0, 0.0]
    resting_pose: 0
  cameras:
    camera0:
      name: camera0
      width: 640
      height: 480
      focal: !FovDegrees {y: 45.0}
      depth: true
      label: true
      # No colour image: perception reads depth and labels only, and each image crosses LCM.
      rgb: false
      z_near: 0.1
      z_far: 3.0
      X_PB:
        translation: [0.95, 0.0, 0.75]
        rotation: !Rpy {deg: [-147.0, 0.0, 90.0]}
      # Images go on their own bus (a 1.2 MB depth image per frame), two frames a second.
      lcm_bus: camera
      fps: 2.0
  grasping:
    generator: !Heuristic {}
    num_samples: 400
  visualization:
    publish_contacts: false
  model_drivers:
    iiwa14: !IiwaDriver
      hand_model_name: robotiq_3f
      control_mode: position_only
      lcm_bus: default
    robotiq_3f: !Robotiq3FDriver
      hostname: 127.0.0.1
      port: 50200
  lcm_buses:
    # ttl=0: nothing leaves this machine. recv_buf_size lets a whole compressed image frame queue up.
    default: {lcm_url: "udpm://239.255.76.67:7667?ttl=0"}
    camera: {lcm_url: "udpm://239.255.76.67:7668?ttl=0&recv_buf_size=4194304"}
  hardware:
    # The emulator renders the camera in the same process as the physics, so its status is less
    # regular than the robot's 5 ms, and far less on a loaded 2-core machine (gaps of 100 ms were
    # seen): allow 100 periods (0.5 s) here; the robot's default is 3.
    iiwa_status_timeout_periods: 100
