# Run-time parameters of the VERTEX suspension estimator node (standard ros__parameters form).
# Used live:    ros2 run vertex_suspension suspension_node --ros-args --params-file config/estimator.yaml
#               (or: vertex-suspension-node --ros-args --params-file config/estimator.yaml)
# and offline:  vertex-suspension replay BAG --params config/estimator.yaml --out DIR
# Every value is SI. Each entry: meaning [unit] (allowed range); the value here is the default.
# Changes at run time (ros2 param set) are checked; a refused change returns the reason, and an
# accepted one rebuilds and resets the estimator (counted as reset:parameters changed).
/**:
  ros__parameters:
    # corner configuration YAML (empty: the bundled config/vertex.yaml) [-]
    config_path: ""
    # corners to estimate, a subset of fr, fl, rr, rl [-]
    corners: ["fr", "fl", "rr", "rl"]
    # encoder or actuator silence after which a corner's outputs are invalid [s] (0.02 .. 10.0)
    stale_timeout: 0.25
    # period of the staleness watchdog (publishes invalid outputs when all swingarm data stop) [s] (0.005 .. 1.0)
    watchdog_period: 0.05
    # period of /diagnostics [s] (0.05 .. 60.0)
    diagnostics_period: 1.0
    # a stamp this far behind the last one resets the estimator (looping bag, sim time); smaller steps back are rejected as out of order [s] (0.01 .. 3600.0)
    time_jump: 0.5
    # a stamp this far ahead of the newest input is rejected; confirm_forward messages in a row on the new time base reset the estimator [s] (0.05 .. 3600.0)
    max_forward_jump: 2.0
    # messages in a row that confirm a forward time jump [-] (1 .. 100)
    confirm_forward: 3
    # encoder angles beyond the swingarm travel by more than this are rejected; outputs beyond it are invalid [rad] (0.0 .. 0.5)
    travel_margin: 0.05235987755982989
    # actuator lengths beyond the stroke by more than this are rejected [m] (0.0 .. 0.1)
    stroke_margin: 0.0127
    # IMU silence after which the attitude (tip-over margin, load shares) is not used [s] (0.01 .. 60.0)
    imu_timeout: 0.5
    # attitude one-sigma used for the tip-over margin [rad] (0.0 .. 0.5)
    imu_sigma: 0.005235987755982988
    # rebuild a corner model when its attitude load share moves this much [-] (0.0 .. 0.5)
    load_share_update: 0.02
    # spurious-sample threshold in robust standard deviations [-] (1.0 .. 100.0)
    glitch_k: 6.0
    # encoder held-value gate: a repeated value is held when the filter says the arm moved more than this over the repeats (0: off) [rad] (0.0 .. 0.1)
    held_motion: 0.0011504855909142309
    # encoder held-value gate, the drive's witness: a repeated value is held when the drive, through the kinematics, moved the arm more than this (less 15 %) since the value came (0: off) [rad] (0.0 .. 0.1)
    held_drive: 0.0008053399136399616
    # encoder held-value gate, the delayed decision: the repeats of an open run are held back from the filter up to this long and judged with the samples after the run (0.155 as measured; the outputs meanwhile are nowcasts over the held-back time); keep it below stale_timeout less 0.05 s (0: off) [s] (0.0 .. 0.5)
    held_defer_s: 0.0
    # a load-cell value repeating the previous one bit for bit is rejected as held (false: off, for a coarsely quantised cell) [-]
    load_cell_repeat_held: true
    # a glitch-flagged encoder sample is used when within this normalised innovation squared of the filter's prediction (and 3 counts; 0: off) [-] (0.0 .. 100.0)
    glitch_veto: 9.0
    # encoder noise beyond 13-bit quantisation [rad] (0.0 .. 0.1)
    encoder_extra_sigma: 0.0
    # load-cell one-sigma [N] (0.01 .. 10000.0)
    load_cell_sigma: 13.344664845781498
    # drive report lag compensated in the actuator input [s] (0.0 .. 1.0)
    actuator_lag: 0.05
    # stationary one-sigma of the unknown wheel torque [N m] (1.0 .. 100000.0)
    tau_sigma: 500.0
    # correlation time of the wheel torque [s] (0.001 .. 100.0)
    tau_corr: 0.2
    # retention strap + bushing tension rating (tension margin) [N] (1.0 .. 1000000.0)
    strap_tension_rating: 6672.3324228907495
    # margins invalid above this swingarm-angle uncertainty [rad] (1e-06 .. 1.0)
    max_theta_sigma: 0.017453292519943295
    # force margins invalid above this uncertainty [N] (1.0 .. 1000000.0)
    max_force_sigma: 1334.46648457815
    # sag margin invalid above this uncertainty [N m] (1.0 .. 1000000.0)
    max_moment_sigma: 372.84993579113507
    # after a (re)start, while the data say a corner is at rest (encoder within a count and the drive still over 0.5 s), the wheel torque is taken as 0 +- 200 N m for this long, so that the drive's offset is learned at once; a steady torque at rest (a slope) breaks the assumption (0: off) [s] (0.0 .. 60.0)
    rest_prior_s: 1.0
    # model-gap monitor: windowed NIS and whiteness tests of the innovations; /diagnostics and c/model_consistency; phi, forces and margins invalid while inconsistent [-]
    model_monitor: false
    # add the uncertain-parameter (consider) term to the one-sigma of phi, the forces, the wheel load and the offset [-]
    consider_parameters: false
    # lost motion of the actuator's lever pin the filter allows for: at each reversal of the member force the drive's offset variance grows by gap^2/3 (0: off) [m] (0.0 .. 0.02)
    pin_gap: 0.0
    # on the corners with a load cell, learn the member's rate online (a regression of the kinematic deflection on the measured force) and correct phi, the GO and actuator forces, the wheel load and the offset by it; outputs invalid while the member is not a linear spring [-]
    member_rate: false
    # one-sigma of the member rate's error before any data, as k0/k - 1 (0.3: the rate known to +-30 %) [-] (0.01 .. 3.0)
    member_rate_prior_sigma: 0.3
    # residual RMS of the member-rate regression, as a force, above which the member is not a linear spring (its corner's outputs invalid) [N] (1.0 .. 100000.0)
    member_rate_misfit_force: 150.0
    # history depth of the subscriptions (sensor-data QoS: best effort, volatile) and of the reliable output publishers [-] (1 .. 1000); read at start only
    qos_depth: 10
