"""The 3-D tilt filter's error state, shared by the filter (:mod:`.tilt3d`) and its smoother
(:mod:`.tilt3d_smoother`) so that neither imports the other at load time: its size and the
upper-triangle covariance entries a record stores."""

N_ERR = 7  # error state: dtheta_x, dtheta_y [rad], db_x, db_y, db_z [rad/s], dv_x, dv_y [m/s]
_PAIRS = [(i, j) for i in range(N_ERR) for j in range(i, N_ERR)]  # the 28 stored covariance entries
