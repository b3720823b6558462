# Timed waypoint file for trajectory_node (trajectory.name: waypoints, trajectory.waypoints.file: <this file>)
# and `cbha track`. Read by cbha_kinematics.trajectories.load_waypoints; CSV with header t_s,x_m,y_m,z_m works too.
# SI units: t [s] from the start (strictly increasing), position [x, y, z] [m] in cbha_base (the frame of the
# tip pose). Consecutive waypoints are joined by minimum-jerk segments (rest at every waypoint).
# Every point below passes the start-time reachability check with the default geometry (config/cbha.yaml).
waypoints:
  - {t: 0.0, position: [0.0, 0.0, 0.215]}      # straight, mid-range tubes (home)
  - {t: 2.0, position: [0.06, 0.0, 0.195]}
  - {t: 4.0, position: [0.0, 0.06, 0.195]}
  - {t: 6.0, position: [-0.06, 0.0, 0.195]}
  - {t: 8.0, position: [0.0, -0.06, 0.195]}
  - {t: 10.0, position: [0.0, 0.0, 0.215]}     # back home
