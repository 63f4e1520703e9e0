# Parameters of the mavlink_bridge node (smog_drone_sim), generated from smog_drone_sim.params.BridgeParams
# by `make params`: edit the class, not this file.
/**:
  ros__parameters:
    drone_id: ""                    # "" = the last namespace component, e.g. drone_0
    connection: tcp:127.0.0.1:5760  # pymavlink URL: SITL instance i is tcp:127.0.0.1:<5760+10i>; udpin:0.0.0.0:14550; /dev/ttyUSB0
    baud: 57600                     # serial links only
    altitude_m: 10.0                # flight and sensing altitude above home (give each drone its own to separate them)
    speed_m_s: 5.0                  # horizontal speed (MAV_CMD_DO_CHANGE_SPEED)
    arrival_radius_m: 2.0           # arrived when the reported position is this close to the target (and slower than 1 m/s)
    heartbeat_timeout_s: 3.0        # no vehicle HEARTBEAT for this long: link lost
    on_link_return: resume          # resume (fly on) or land, when the link comes back
    map_origin: [0.0]               # the map's SW corner (lat, lon, alt AMSL), shared by every drone of the map; [0.0] = the home is the centre of cell 0
    signing_key: ""                 # MAVLink 2 signing key (64 hex digits or a passphrase); "" = unsigned
    install_signing_key: false      # send the key to the vehicle (SETUP_SIGNING) first: only over a trusted link
    source_system: 245              # the bridge's MAVLink system id
    scenario: ""                    # the field the default sensor samples: "" = FFT07 surrogate, fft07:wind_from=DEG, plume:train|heldout:K, or a field file (on the mission's grid)
    grid_width: 10                  # cells of the mission's grid west to east (a field file's grid must be it)
    grid_height: 10                 # cells of the mission's grid south to north
    resolution: 50.0                # m between neighbouring cell centres (the cell size)
    sensor: field                   # sensor source: field (the scenario at the reported position), or a plugin of entry-point group smog.sensors
    sensor_noise_std: 0.0           # ppm, noise of the field sensor
    seed: 0                         # the mission seed: drone i draws noise stream i of it
    status_period_s: 0.5            # DroneStatus period on <ns>/status
    resend_s: 1.0                   # s between re-sends of the latest observation until a newer waypoint is flown (at-least-once delivery); 0 = never re-send
    security: true                  # sign every protocol message and take only messages that prove their sender (docs/security.md); false: none is signed or checked
    keystore: ""                    # the mission keystore (python -m smog_common.keystore create DIR --drones N); '' = $SMOG_KEYSTORE
    max_sample_age_s: 1.0           # s: an arrival seen later than this (or while the link is down) is not sensed; the vehicle is sent to the cell again for a fresh position
