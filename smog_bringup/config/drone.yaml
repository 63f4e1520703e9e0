# Parameters of the drone node (smog_drone_sim), generated from smog_drone_sim.params.DroneParams
# by `make params`: edit the class, not this file.
/**:
  ros__parameters:
    drone_id: ""           # "" = the last namespace component, e.g. drone_0
    scenario: ""           # the truth field it senses: "" = FFT07 trial-28 surrogate, fft07:wind_from=DEG, plume:train|heldout:K, or a field file (CSV x_m,y_m,ppm or .npz)
    next_scenario: ""      # a changed plume: the field it senses from episode switch_episode on ("" = none)
    switch_episode: 0      # the first episode of next_scenario
    grid_width: 10         # cells of the mission's grid west to east (a field file's grid must be it)
    grid_height: 10        # cells of the mission's grid south to north
    resolution: 50.0       # m between neighbouring cell centres (the cell size)
    speed: 5.0             # m/s, constant flight speed V
    hover_s: 5.0           # s hovering to sense after each move
    time_scale: 0.0        # 0 = as fast as possible, 1 = real time, 0.1 = ten times faster
    sensor_noise_std: 0.0  # ppm (the paper: negligible); BLUE's v0 should be its square
    seed: 0                # the mission seed: drone i draws noise stream i of it
    altitude_m: 2.0        # sensing height reported in positions (FFT07 detectors: 2 m)
    status_period_s: 0.5   # heartbeat period on <ns>/status
    resend_s: 1.0          # s between re-sends of the latest observation until a newer waypoint is flown (at-least-once delivery); 0 = never re-send
    security: true         # sign every protocol message and take only messages that prove their sender (docs/security.md); false: none is signed or checked
    keystore: ""           # the mission keystore (python -m smog_common.keystore create DIR --drones N); '' = $SMOG_KEYSTORE
