# VERTEX suspension configuration, in the dissertation's units (Appendix A.1).
# Converted to SI once, at load (vertex_suspension/params.py). Weights are in lbs (lbf), lengths
# in inches, rates in lbf/in, damping in lbf*s/in (lbf/(in/s)^(n+1) for exponent n), angles in rad.
#
# Frame 0: origin at the swingarm pivot, x along the swingarm at theta = 0 (towards the wheel),
# y up. Points on the swingarm are [length down the arm, height above its axis]; chassis points
# are [x, y]. Keys not in Appendix A.1 are marked "added" with their meaning.
#
# The mount coordinates are not in the dissertation; they were fitted to its published
# landmarks by `vertex-suspension calibrate` (see README, "How the geometry was chosen").

Rover:
  name: VERTEX
  sprung_mass: 1400.0            # lbs, whole rover (L9)
  sprung_mass_xy: [-26.58, 14.0] # in, sprung CG from the FR pivot [along the FR swingarm, up] (chassis centre)
  unsprung_mass: 250.0           # lbs per wheel (L9)
  chassis_size: [88.0, 118.0]    # in, [track, wheelbase] between wheel centres at caster_reference_angle
  swingarm_length: 34.5          # in, pivot to steering bolt point (L10)
  swingarm_dia: 3.0              # in
  swingarm_ID: 2.5               # in
  swingarm_mass: 50.0            # lbs (L9)
  swingarm_range: [-0.2408554, 0.7853982]   # rad, -13.8 .. 45.0 deg (L1); upper = rubber hard stop
  over_wheel_steering_length: 28.0           # in, bolt point to wheel centre (L10)
  caster_angle: 0.0              # rad, steering-axis tilt from vertical (+ wheel outboard) ...
  caster_reference_angle: 0.3490659          # added: rad, ... at this swingarm angle (20 deg, mid-travel)
  upper_bushing_rate: 6000.0     # lbf/in, rubber hard stop
  upper_bushing_damp_pos: 40.0   # lbf*s/in
  upper_bushing_damp_neg: 40.0   # lbf*s/in
  upper_hard_stop_radius: 17.25  # added: in, contact radius of the hard stop (l_sw / 2, section 3.3.6.1)
  planet_g: 1.0                  # fraction of standard gravity (0.1654 Moon, 0.3794 Mars)
  wheel_radius: 15.0             # in
  pivot_friction_radius: 2.0     # added: in, radius at which the pivot friction forces act
  pivot_friction_Fs_pos: 60.0    # lbf
  pivot_friction_Fc_pos: 40.0    # lbf
  pivot_friction_vs_pos: 0.05    # rad/s
  pivot_friction_sigma_pos: 150.0  # lbf*s/rad at the friction radius
  pivot_friction_delta_pos: 2.0  # -
  pivot_friction_Fs_neg: 60.0
  pivot_friction_Fc_neg: 40.0
  pivot_friction_vs_neg: 0.05
  pivot_friction_sigma_neg: 150.0
  pivot_friction_delta_neg: 2.0
  friction_velocity_scale: 0.005  # added: rad/s, sgn(w) ~ tanh(w / scale)
  wheels_in_contact: 4           # added: n of eq. 2.6
  wheel_moment_margin: 1.3       # added: lever-arm factor of eq. 2.6

Prismatic_SEA:
  name: PA-17 + SEE
  min_length: 15.8051               # in, actuator pin to pin, retracted
  max_length: 23.8051               # in, actuator pin to pin, extended (8 in stroke, L7)
  spring_constant: 400.0         # lbf/in, SEE spring
  damping_coeff_SEA_exp_pos: 0.0   # -, SEE damping exponent n (phi_dot > 0; table lists lbf*s/in)
  damping_coeff_SEA_exp_neg: 0.0   # -, errata 5: the negative side has its own exponent
  damping_coefficient_SEA_pos: 15.0  # lbf*s/in
  damping_coefficient_SEA_neg: 15.0  # lbf*s/in
  SEA_bushing_rate: 3800.0       # lbf/in, bushings + retention strap (L15)
  SEA_bushing_damp_pos: 30.0     # lbf*s/in
  SEA_bushing_damp_neg: 30.0     # lbf*s/in
  spring_preload: 1.125          # in
  strap_precompression: 0.25     # added: in, compression needed to fit the strap (section 3.2.3.2)
  uncompressed_length: 15.3558      # in, SEE eye to eye at its strap length (phi = 0)
  pivot_springSide: [-1.004, 7.809]  # in, lever pivot to SEE mount at phi = 0
  pivot_actSide: [3.728, -0.09]      # in, lever pivot to actuator mount at phi = 0
  pivot_mount: [-2.644, 21.862]      # in, lever pivot from the swingarm pivot (chassis)
  lower_spring_mount_xy: [-19.0, 30.014]  # in, SEE lower (chassis) mount
  actuator_mounting_point: [5.611, -0.314]   # in, [length down the swingarm, height]
  phi_max: 0.7853982             # added: rad, lever limit (upper bushing, section 3.2.4)
  actuator_force_rating: 2000.0  # added: lbf, PA-17 rating (L7)
  load_cell_rate: 3800.0         # added: lbf/in, load cell + its bushings when it replaces the SEE

Gravity_Offset_Spring:
  name: Radflo dual-rate
  spring_constants: [200.0, 400.0]   # lbf/in [upper, lower] (L3)
  spring_lengths: [14.0, 14.0]       # in
  preload: 1.0                       # in (L3)
  rate_changeover: 9.125             # in, crossover ring distance d_CRs (L3)
  chassis_mounting_point: [-1.797, 31.645]   # in
  swingarm_mounting_point: [12.287, 2.836]   # in, [length down the arm, height]
  uncompressed_length: 35.43         # in, eye to eye at full extension (L2)
  travel: 14.0                       # added: in, damper stroke (L2)
  preload_zero_line: 2.5625          # added: in, thread before the preload rings touch (eq. 3.20)
  connector_stickout: 1.5625         # added: in, slider stick-out inside the spring (eq. 3.20)
  GO_damping_coefficient_pos: 10.0   # lbf*s/in
  GO_damping_coefficient_neg: 10.0   # lbf*s/in
  GO_damping_exponent_pos: 0.0       # -
  GO_damping_exponent_neg: 0.0       # -

# Added section: the corners and what each has fitted. In the validation setup the FR corner's
# SEE is replaced by a load cell (rigidising it); load_share = fraction of the sprung mass.
Corners:
  fr: {load_cell: true, load_share: 0.25}
  fl: {load_cell: false, load_share: 0.25}
  rr: {load_cell: false, load_share: 0.25}
  rl: {load_cell: false, load_share: 0.25}
