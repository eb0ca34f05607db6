# melfa_rv4frl.yaml with every device replaced by its simulator on this machine:
# MELFA MXT on UDP 127.0.0.1, Robotiq gripper and FT 300 on pty pairs, and the GelSight
# camera plugin replaying the frames Taxim renders as the gel touches (plugins/simulators/).
# The plugins are the real ones; "loopback:NAME" is replaced with the simulator's address.
name: melfa_rv4frl_loopback
sensor:
  plugin: gelsight_mini
  params:
    source: loopback:tactile
    crop_fraction: 0.0            # the feed writes 240x320 frames, already cropped
    mm_per_pixel: 0.0590          # Taxim's GelSight Mini render (18.88 mm / 320 px)
    background_frames: 10
    frame_timeout_s: 10.0
robot:
  plugin: melfa
  params:
    host: 127.0.0.1
    port: loopback:melfa
    controller: CR800
    surface_z_mm: 100.0
    speed_mm_s: 500
    gripper:
      port: loopback:gripper
      slave: 9
      # the 2F simulator is a thread on this machine's shared cores, not an RS-485 device:
      # beside CPU burners it may answer later than a real 2F's 100 ms (the faults it
      # injects are replies, not delays)
      timeout_s: 0.5
    ft_sensor:
      kind: ft300
      port: loopback:ft300
    insertion:
      speed_mm_s: 5.0
      push_fraction: 0.8
estimator:
  plugin: touch2insert
  params:
    gradient_model: cnn            # the paper's CNN (plugins/estimator/cnn.py); mlp and lut also ship
logger:
  plugin: mcap
  params: {}
frames:
  T_w_jig: {x_mm: 300.0, y_mm: -150.0, theta_deg: 0.0}
  T_w_hole_nominal: {x_mm: 450.0, y_mm: 100.0, theta_deg: 0.0}
  T_ee_sensor: {x_mm: 0.0, y_mm: 40.0, theta_deg: 0.0}
  T_p_ee: {x_mm: 0.0, y_mm: 0.0, theta_deg: 0.0}
  safe_height_mm: 50.0
simulation:
  hole_offset_mm: 4.0
  hole_rotation_deg: 360.0
loopback:
  surface_z_mm: 100.0
  tactile:                        # the simulated sensor's noise (as recipes/cells/sim.yaml)
    pixel_noise_sigma: 1.0
    illumination_drift: 0.01
    exposure_drift: 0.01
  contact:
    friction_coefficient: 0.3
