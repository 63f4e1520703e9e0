# Parameters of the views node (smog_bringup), generated from smog_bringup.views.ViewsParams
# by `make params`: edit the class, not this file.
/**:
  ros__parameters:
    n_drones: 3     # the fleet drone_0 .. drone_<n_drones - 1> whose waypoints and observations are drawn
    security: true  # sign every protocol message and take only messages that prove their sender (docs/security.md); false: none is signed or checked
    keystore: ""    # the mission keystore (python -m smog_common.keystore create DIR --drones N); '' = $SMOG_KEYSTORE
